//! Predictive control in the closed loop: fitting the pseudo-open-loop controllers of
//! [`tetrad_sim::control::predictive`] from training telemetry, reading and writing their
//! files, and tuning them on top of the tuned OMGI profiles (`tetrad tune --predictive-from`,
//! `sim/presets/vlt-paper-predictive.toml`).
//!
//! **Fitting.** A telemetry run of the loop as configured (its controller, modes, denoiser) on
//! the training seed 1000 gives, per mode, the measurement's sensitivity γ_k and noise σ_k and
//! the disturbance; the controller is fitted from it; a second telemetry run **under the fitted
//! controller** refits it, since the PyWFS's optical gain (part of γ_k) grows as the residual
//! shrinks. Evaluation seeds (< 1000) are never used.
//!
//! **Tuning.** For every profile of a tuned file (noisy and denoised sides), the candidates are
//! the profile's own OMGI integrator and the fitted controllers of
//! [`PredictiveTuneOptions::kinds`] (POLC, Kalman, linear predictors of given orders); each is
//! validated on the training seed 1010 (or the mean SR over the seeds 1010, 1020, … of
//! [`PredictiveTuneOptions::validation_seeds`]: one seed's SR scatters by several points where
//! the candidates are close, and picked controllers that lost on the evaluation seeds under
//! boiling 0.999), and the best validation SR is kept (on several seeds a predictive
//! controller only where its mean paired gain over the integrator exceeds the noise of the
//! seeds' mean: [`replaces`]).

use std::path::Path;

use anyhow::{Context, Result, bail};
use serde::de::DeserializeOwned;
use tetrad_denoise::DenoiseConfig;
use tetrad_sim::control::predictive::DEFAULT_FORGETTING;
use tetrad_sim::control::{
    KalmanConfig, ModalTelemetry, PolcConfig, PredictorConfig, fit_kalman, fit_online_predictor,
    fit_polc, fit_predictor,
};
use tetrad_sim::{ControllerConfig, ScaoConfig};

use crate::control::{
    Candidate, LoopCase, TUNE_SEED, TunedFile, TunedProfile, VALIDATION_SEED, apply_profile,
    loop_filter, run_case, with_seed,
};

/// Which predictive controller to fit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PredictiveKind {
    /// POLC with the modal MMSE reconstructor.
    Polc,
    /// Per-mode Kalman filter on AR(2) models.
    Kalman,
    /// Per-mode linear predictor of this order.
    Predictor(usize),
    /// The linear predictor of this order with the online RLS update
    /// ([`tetrad_sim::control::OnlineConfig`]: forgetting
    /// [`tetrad_sim::control::predictive::DEFAULT_FORGETTING`], the fitted coefficients
    /// weighing [`TRAINING_STEPS`] samples).
    OnlinePredictor(usize),
}

/// Training runs last at least this many steps (2 s at 1 kHz: the screens of the vlt-paper
/// preset do not repeat within them).
pub const TRAINING_STEPS: usize = 2000;

/// Default order of the linear predictor.
pub const DEFAULT_ORDER: usize = 32;
/// Ridge regularisation of the linear predictor's fit (relative to the normal matrix's mean
/// diagonal).
pub const RIDGE: f64 = 1e-3;

impl PredictiveKind {
    /// `polc`, `kalman`, `predictor` or `predictor-N` (order N), `predictor-online` or
    /// `predictor-N-online` (with the online update).
    pub fn parse(s: &str) -> Option<Self> {
        let order = |n: &str| n.parse().ok().filter(|&n: &usize| n > 0);
        match s {
            "polc" => Some(Self::Polc),
            "kalman" => Some(Self::Kalman),
            "predictor" => Some(Self::Predictor(DEFAULT_ORDER)),
            "predictor-online" => Some(Self::OnlinePredictor(DEFAULT_ORDER)),
            _ => {
                let n = s.strip_prefix("predictor-")?;
                match n.strip_suffix("-online") {
                    Some(n) => order(n).map(Self::OnlinePredictor),
                    None => order(n).map(Self::Predictor),
                }
            }
        }
    }

    /// Its name (`predictor-N` with the order, `predictor-N-online`).
    pub fn name(&self) -> String {
        match self {
            Self::Polc => "polc".into(),
            Self::Kalman => "kalman".into(),
            Self::Predictor(n) => format!("predictor-{n}"),
            Self::OnlinePredictor(n) => format!("predictor-{n}-online"),
        }
    }

    /// Fit the controller from telemetry (after the discarded steps) of a loop with `delay`.
    pub fn fit(&self, t: &ModalTelemetry, delay: usize) -> Result<ControllerConfig> {
        Ok(match self {
            Self::Polc => ControllerConfig::Polc(fit_polc(t, delay)?),
            Self::Kalman => ControllerConfig::Kalman(fit_kalman(t, delay)?),
            Self::Predictor(n) => ControllerConfig::Predictor(fit_predictor(t, delay, *n, RIDGE)?),
            Self::OnlinePredictor(n) => ControllerConfig::Predictor(fit_online_predictor(
                t,
                delay,
                *n,
                RIDGE,
                DEFAULT_FORGETTING,
                TRAINING_STEPS as f64,
            )?),
        })
    }
}

/// The number of modes a controller config handles (None: any, the integrator).
pub fn controller_modes(c: &ControllerConfig) -> Option<usize> {
    match c {
        ControllerConfig::Integrator | ControllerConfig::Close(_) => None,
        ControllerConfig::Gains { gains } => Some(gains.len()),
        ControllerConfig::Polc(p) => Some(p.gamma.len()),
        ControllerConfig::Kalman(k) => Some(k.gamma.len()),
        ControllerConfig::Predictor(p) => Some(p.gamma.len()),
    }
}

/// Check a predictive controller config (the errors name the key, element and value).
pub fn validate_controller(c: &ControllerConfig) -> Result<()> {
    match c {
        ControllerConfig::Polc(p) => p.validate()?,
        ControllerConfig::Kalman(k) => k.validate()?,
        ControllerConfig::Predictor(p) => p.validate()?,
        _ => {}
    }
    Ok(())
}

fn read_file<T: DeserializeOwned>(what: &str, path: &Path) -> Result<T> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    toml::from_str(&text).with_context(|| format!("{what} file {}", path.display()))
}

/// A controller file of `kind` (its keys, see [`PolcConfig`], [`KalmanConfig`],
/// [`PredictorConfig`]; a `kind` key is accepted and must match). Errors name the file, the
/// key and the value.
pub fn load_controller(kind: &str, path: &Path) -> Result<ControllerConfig> {
    let table: toml::Table = read_file(kind, path)?;
    if let Some(k) = table.get("kind")
        && k.as_str() != Some(kind)
    {
        bail!(
            "{kind} file {}: key 'kind' is {k}, expected \"{kind}\"",
            path.display()
        );
    }
    let mut table = table;
    table.remove("kind");
    let value = toml::Value::Table(table);
    let parse_err = |e: toml::de::Error| anyhow::anyhow!("{kind} file {}: {e}", path.display());
    let c = match kind {
        "polc" => ControllerConfig::Polc(PolcConfig::deserialize(value).map_err(parse_err)?),
        "kalman" => ControllerConfig::Kalman(KalmanConfig::deserialize(value).map_err(parse_err)?),
        "predictor" => {
            ControllerConfig::Predictor(PredictorConfig::deserialize(value).map_err(parse_err)?)
        }
        other => bail!("unknown predictive controller '{other}' (polc, kalman, predictor)"),
    };
    validate_controller(&c).with_context(|| format!("{kind} file {}", path.display()))?;
    Ok(c)
}

use serde::Deserialize;

/// The TOML text of a predictive controller config (with its `kind`), for `--save-controller`.
pub fn controller_toml(c: &ControllerConfig) -> Result<String> {
    Ok(toml::to_string(c)?)
}

/// Fit a predictive controller for a loop: telemetry on the training seed 1000 under the loop's
/// controller, fit, telemetry under the fitted controller, refit. Returns the controller.
pub fn fit_for_loop(
    cfg: &ScaoConfig,
    denoise: Option<&DenoiseConfig>,
    kind: PredictiveKind,
) -> Result<ControllerConfig> {
    let delay = cfg.control.delay;
    let mut train = with_seed(cfg, TUNE_SEED);
    train.run.iterations = train.run.iterations.max(TRAINING_STEPS);
    let mut fitted = None;
    for pass in 1..=2 {
        if let Some(c) = fitted.take() {
            train.control.controller = c;
        }
        let out = run_case(&LoopCase {
            label: format!("{} training pass {pass}", kind.name()),
            config: train.clone(),
            denoise: denoise.cloned(),
            telemetry: true,
            kl_modes: None,
        })?;
        if out.result.diverged {
            match pass {
                1 => bail!(
                    "{}: the training loop diverged (train under a stable controller, e.g. --tuned)",
                    kind.name()
                ),
                // the refit under the first fit diverged: keep the first fit
                _ => return Ok(train.control.controller),
            }
        }
        let tel = out
            .telemetry
            .with_context(|| format!("{}: no telemetry", kind.name()))?;
        fitted = Some(
            kind.fit(&tel, delay)
                .with_context(|| format!("fitting {} from telemetry pass {pass}", kind.name()))?,
        );
    }
    fitted.context("no fit")
}

/// Options of [`tune_predictive`].
#[derive(Clone, Debug)]
pub struct PredictiveTuneOptions {
    /// Loop steps of every training and validation run.
    pub iterations: usize,
    /// Steps discarded.
    pub discard: usize,
    /// Candidate controllers.
    pub kinds: Vec<PredictiveKind>,
    /// Validation seeds (≥ 1): [`validation_seeds`] of this many; each candidate's validation
    /// SR is their mean (1: the seed 1010 alone, as before the option).
    pub validation_seeds: usize,
}

/// The first `n` validation seeds: 1010, 1020, … (training seeds, away from the telemetry's
/// 1000 and its noise seed 1001).
pub fn validation_seeds(n: usize) -> Vec<u64> {
    (0..n as u64).map(|i| VALIDATION_SEED + 10 * i).collect()
}

/// Tune predictive controllers on top of every profile of `from` (both sides): the candidates
/// are the profile's OMGI integrator and each fitted kind, validated on the training seed 1010
/// (the mean over [`PredictiveTuneOptions::validation_seeds`] seeds); the best validation SR
/// wins, a predictive controller only where it beats the integrator by more than the seeds'
/// noise ([`replaces`]). The profiles keep their modes, normalisation, α and gains;
/// a predictive winner adds its `controller` and names itself in `method`.
pub fn tune_predictive(
    base: &ScaoConfig,
    denoise: &DenoiseConfig,
    from: &TunedFile,
    opts: &PredictiveTuneOptions,
    command: String,
    tick: &(dyn Fn() + Sync),
) -> Result<TunedFile> {
    use rayon::prelude::*;
    if opts.validation_seeds == 0 {
        bail!("validation_seeds must be ≥ 1");
    }
    let jobs: Vec<(bool, &TunedProfile)> = from
        .noisy
        .iter()
        .map(|p| (false, p))
        .chain(from.paper.iter().map(|p| (true, p)))
        .collect();
    let tuned: Vec<(bool, TunedProfile)> = jobs
        .par_iter()
        .map(|&(denoised, p)| {
            let r = tune_profile(base, denoise, denoised, p, opts).map(|t| (denoised, t));
            tick();
            r
        })
        .collect::<Result<_>>()?;
    let mut out = from.clone();
    out.command = command;
    out.noisy = tuned.iter().filter(|t| !t.0).map(|t| t.1.clone()).collect();
    out.paper = tuned.iter().filter(|t| t.0).map(|t| t.1.clone()).collect();
    // the source's hybrid profiles were not re-validated here: leave them out
    out.hybrid = Vec::new();
    Ok(out)
}

fn tune_profile(
    base: &ScaoConfig,
    denoise: &DenoiseConfig,
    denoised: bool,
    p: &TunedProfile,
    opts: &PredictiveTuneOptions,
) -> Result<TunedProfile> {
    let mut cfg = base.clone();
    cfg.run.magnitude = p.magnitude;
    cfg.run.iterations = opts.iterations;
    cfg.run.discard = opts.discard;
    let mut den = denoised.then(|| loop_filter(&cfg, denoise.clone()));
    // the profile's own controller (OMGI gains), not any predictive one it may carry
    let omgi = TunedProfile {
        controller: None,
        ..p.clone()
    };
    apply_profile(&mut cfg, den.as_mut(), &omgi);
    let side = if denoised { "paper" } else { "noisy" };
    let seeds = validation_seeds(opts.validation_seeds);
    // the SR and modal gain of a controller: their means over the validation seeds, the seeds'
    // loops in parallel
    let validate = |c: &ControllerConfig, label: &str| -> Result<(f64, f64, Vec<f64>)> {
        use rayon::prelude::*;
        let runs = seeds
            .par_iter()
            .map(|&seed| {
                let mut v = with_seed(&cfg, seed);
                v.control.controller = c.clone();
                let o = run_case(&LoopCase {
                    label: format!(
                        "predictive {side} mag {} {label} validation seed {seed}",
                        p.magnitude
                    ),
                    config: v,
                    denoise: den.clone(),
                    telemetry: true,
                    kl_modes: None,
                })?;
                Ok((
                    o.result.sr_marechal_2200nm,
                    o.modal_gain.unwrap_or(f64::NAN),
                ))
            })
            .collect::<Result<Vec<(f64, f64)>>>()?;
        let srs: Vec<f64> = runs.iter().map(|r| r.0).collect();
        let gains: Vec<f64> = runs.iter().map(|r| r.1).collect();
        Ok((mean(&srs), mean(&gains), srs))
    };
    let (sr0, g0, srs0) = validate(&cfg.control.controller, "omgi")?;
    let mut candidates = vec![Candidate::new("omgi", sr0, &srs0)];
    let mut best = TunedProfile {
        validation_sr: sr0,
        modal_gain: g0,
        controller: None,
        ..p.clone()
    };
    for kind in &opts.kinds {
        let c = match fit_for_loop(&cfg, den.as_ref(), *kind) {
            Ok(c) => c,
            Err(e) => {
                eprintln!(
                    "predictive {side} mag {}: {} not fitted: {e:#}",
                    p.magnitude,
                    kind.name()
                );
                continue;
            }
        };
        let (sr, g, srs) = validate(&c, &kind.name())?;
        candidates.push(Candidate::new(&kind.name(), sr, &srs));
        if replaces(&srs0, &srs, best.validation_sr) {
            best = TunedProfile {
                validation_sr: sr,
                modal_gain: g,
                method: kind.name(),
                controller: Some(c),
                ..p.clone()
            };
        }
    }
    best.candidates = candidates;
    Ok(best)
}

/// The SR scatter of one seed between paired loops whose difference cannot matter, at 1000
/// steps (± 2 points): the noise of one seed's paired SR difference.
pub const SEED_SCATTER: f64 = 0.02;

/// Whether a predictive candidate of validation SRs `srs` (one per validation seed) replaces
/// the best so far (mean SR `best`, at least the integrator's). With one seed: its SR above
/// the best so far (the tuner before `--validation-seeds`). With n ≥ 2 seeds: its mean paired
/// gain over the integrator's SRs `integrator` must reach the noise of an n-seed mean,
/// [`SEED_SCATTER`]/√n (1.15 points on 3 seeds), and its mean the best so far. (The rule
/// before it asked for a win on every seed: with ± 2 points per seed it rejects a real gain of
/// 1.5 points on 3 seeds about half the time, and it kept the integrator in frozen flow at
/// 15.5 against a Kalman filter +0.7, +4.7 and −0.7 points on the seeds 1010, 1020, 1030.)
pub fn replaces(integrator: &[f64], srs: &[f64], best: f64) -> bool {
    let n = srs.len();
    if n == 0 || n != integrator.len() {
        return false;
    }
    if n == 1 {
        return srs[0] > best;
    }
    let gain = srs.iter().zip(integrator).map(|(s, i)| s - i).sum::<f64>() / n as f64;
    gain >= SEED_SCATTER / (n as f64).sqrt() && mean(srs) > best
}

/// The mean of the validation seeds' values (one seed: its value exactly).
fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_candidate_replaces_the_integrator_only_by_more_than_the_seed_noise() {
        // one seed: the best SR wins, as before the option (its mean is its SR, bit for bit)
        for x in [0.0, 0.1234567, 0.8765432109876543] {
            assert_eq!(mean(&[x]).to_bits(), x.to_bits());
        }
        assert!(replaces(&[0.5], &[0.51], 0.5));
        assert!(!replaces(&[0.5], &[0.5], 0.5));
        assert!(
            !replaces(&[0.5], &[0.55], 0.56),
            "below the best candidate so far"
        );
        // three seeds: the mean paired gain must reach 2/√3 = 1.155 points
        let integrator = [0.55, 0.60, 0.57];
        assert!(
            replaces(&integrator, &[0.62, 0.66, 0.56], 0.573),
            "+4.0 points on the mean, one seed lost"
        );
        assert!(
            !replaces(&integrator, &[0.56, 0.61, 0.58], 0.573),
            "+1.0 point on every seed: within the noise"
        );
        assert!(replaces(&integrator, &[0.563, 0.613, 0.583], 0.573));
        assert!(
            !replaces(&integrator, &[0.62, 0.66, 0.56], 0.62),
            "below the best candidate so far"
        );
        assert!(
            !replaces(&integrator, &[0.66, 0.71], 0.573),
            "a seed missing"
        );
        // four seeds: 1 point
        assert!(replaces(&[0.5; 4], &[0.511, 0.509, 0.49, 0.53], 0.5));
        assert!(!replaces(&[0.5; 4], &[0.509, 0.509, 0.49, 0.53], 0.5));
    }

    #[test]
    fn kinds_parse_and_name_round_trip() {
        for (text, kind) in [
            ("polc", PredictiveKind::Polc),
            ("kalman", PredictiveKind::Kalman),
            ("predictor", PredictiveKind::Predictor(DEFAULT_ORDER)),
            ("predictor-8", PredictiveKind::Predictor(8)),
            (
                "predictor-online",
                PredictiveKind::OnlinePredictor(DEFAULT_ORDER),
            ),
            ("predictor-16-online", PredictiveKind::OnlinePredictor(16)),
        ] {
            assert_eq!(PredictiveKind::parse(text), Some(kind), "{text}");
            assert_eq!(PredictiveKind::parse(&kind.name()), Some(kind));
        }
        for bad in [
            "predictor-0",
            "predictor-x",
            "predictor-0-online",
            "predictor--online",
            "kalman-online",
            "",
        ] {
            assert_eq!(PredictiveKind::parse(bad), None, "{bad}");
        }
    }

    #[test]
    fn validation_seeds_start_at_the_one_seed_and_stay_training_seeds() {
        assert_eq!(validation_seeds(1), vec![VALIDATION_SEED]);
        assert_eq!(validation_seeds(3), vec![1010, 1020, 1030]);
        // never the telemetry's seeds (atmosphere 1000, noise 1001) nor evaluation ones
        let s = validation_seeds(50);
        assert!(
            s.iter()
                .all(|&x| x >= 1000 && x != TUNE_SEED && x != TUNE_SEED + 1)
        );
        assert!(validation_seeds(0).is_empty());
    }
}
