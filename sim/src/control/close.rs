//! CLOSE: per-mode gains driven online by the lag autocorrelation of the measurements (see the
//! [module documentation](super)).

use serde::{Deserialize, Serialize};

use super::{ControlError, Controller, invalid};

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
