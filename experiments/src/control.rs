//! Modal control and α schemes in the closed loop: loop cases (frame processor × controller ×
//! α scheme), OMGI training from telemetry, the tuned profiles (`tetrad tune`,
//! `sim/presets/vlt-paper-tuned.toml`) and their application (`tetrad simulate --tuned`).
//!
//! **Seeds.** Tuning uses training seeds only (≥ 1000): the telemetry runs use atmosphere seed
//! 1000 (noise 1001), the validation runs that pick among candidates seed 1010 (noise 1011).
//! Evaluation (the control experiment) uses seeds < 1000.
//!
//! **OMGI in simulation.** The training run records, for every controlled mode, the true
//! disturbance (the atmosphere's coefficient: the pseudo-open-loop signal), the true residual
//! and the measurement. The measurement's sensitivity γ_k (PyWFS optical gain × the denoiser's
//! modal gain) is the least-squares slope of the measurement on the true residual, the noise
//! is what is left, and the gain minimises the modelled residual of the integrator with the
//! loop's delay ([`tetrad_sim::control::OmgiParams`]). A real system has no true
//! residual: it would take γ_k from a calibration through the denoiser or from CLOSE.

use std::path::Path;

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use tetrad_denoise::{AlphaSchemeConfig, DenoiseConfig};
use tetrad_sim::control::{ModalTelemetry, OmgiMode, OmgiParams};
use tetrad_sim::{ControllerConfig, Normalisation, RunOptions, RunResult, ScaoConfig, paper_modes};

use crate::loop_run::filter_detector;

/// One closed loop to run: the loop config (seeds, controller, modes, normalisation) and the
/// frame processor (None: the noisy frames).
#[derive(Clone, Debug)]
pub struct LoopCase {
    /// Label (configuration name).
    pub label: String,
    /// The loop.
    pub config: ScaoConfig,
    /// The denoiser, if any.
    pub denoise: Option<DenoiseConfig>,
    /// Record modal telemetry (for OMGI and the loop's modal gain).
    pub telemetry: bool,
    /// Record the residual's coefficients on this many modes (residual variance per mode).
    pub kl_modes: Option<usize>,
}

/// What a [`LoopCase`] gave.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CaseOutcome {
    /// Label.
    pub label: String,
    /// Magnitude.
    pub magnitude: f64,
    /// Atmosphere seed.
    pub seed: u64,
    /// The run's result (the per-step residual is dropped).
    pub result: RunResult,
    /// Modal gain of the loop's measurement: Σ m·e / Σ e² over the controlled modes and the
    /// recorded steps (m the measurement, e the true residual coefficient), when telemetry ran.
    pub modal_gain: Option<f64>,
    /// Median over the controlled modes of the measurement's modal SNR
    /// ([`tetrad_sim::control::ModeQuality::snr`]: γₖ² Var(eₖ) / Var(mₖ − γₖ eₖ)) over the
    /// recorded steps, when telemetry ran.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub modal_snr_median: Option<f64>,
    /// Residual variance per mode over the recorded steps (m²), when asked.
    pub kl_variance: Option<Vec<f64>>,
    /// Telemetry after the discarded steps (not serialised).
    #[serde(skip)]
    pub telemetry: Option<ModalTelemetry>,
}

/// Run one case (its own calibration).
pub fn run_case(case: &LoopCase) -> Result<CaseOutcome> {
    let mut outcome = run_case_full(case, None)?.outcome;
    outcome.result.residual_rms_nm_per_step = Vec::new();
    Ok(outcome)
}

/// What [`run_case_full`] gives beside the outcome.
#[derive(Clone, Debug)]
pub struct FullOutcome {
    /// The outcome.
    pub outcome: CaseOutcome,
    /// Calibration time (s) and, of it, the interaction matrix (s).
    pub calibration_s: (f64, f64),
    /// Where the calibration came from (computed, stored in or read from the cache).
    pub calibration_source: tetrad_sim::CalibrationSource,
    /// The long-exposure science PSF (side, row-major, in units of the diffraction-limited
    /// peak), when asked.
    pub psf: Option<(usize, Vec<f64>)>,
}

/// Run one case, also returning the calibration times and, with `psf_padding`, the
/// long-exposure science PSF (zero-padding factor: 4 → λ/(4D) pixels); the result keeps the
/// residual RMS of every step.
pub fn run_case_full(case: &LoopCase, psf_padding: Option<usize>) -> Result<FullOutcome> {
    let options = RunOptions {
        telemetry: case.telemetry,
        kl_coefficients: case.kl_modes,
        psf_padding,
        ..RunOptions::default()
    };
    let out = crate::run::run_loop(
        &case.config,
        case.denoise.as_ref(),
        &options,
        &case.label,
        &mut [],
    )?;
    let (result, rec) = (out.result, out.recordings);
    let discard = case.config.run.discard;
    let telemetry = rec.telemetry.map(|t| after(&t, discard));
    let modal_gain = telemetry.as_ref().and_then(|t| {
        let (mut me, mut ee) = (0.0, 0.0);
        for (m, e) in t.measurement.iter().zip(&t.residual) {
            me += m * e;
            ee += e * e;
        }
        (ee > 0.0).then_some(me / ee)
    });
    let modal_snr_median = telemetry.as_ref().and_then(|t| {
        let mut snr: Vec<f64> = t
            .mode_quality(0)
            .iter()
            .map(|q| q.snr())
            .filter(|v| !v.is_nan())
            .collect();
        snr.sort_by(f64::total_cmp);
        snr.get(snr.len() / 2).copied()
    });
    let kl_variance = rec.kl_coefficients.map(|(n, c)| {
        let steps = c.len() / n.max(1);
        let from = discard.min(steps);
        let rows = (steps - from).max(1) as f64;
        (0..n)
            .map(|k| {
                let v: Vec<f64> = (from..steps).map(|t| f64::from(c[t * n + k])).collect();
                let mean = v.iter().sum::<f64>() / rows;
                v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / rows
            })
            .collect()
    });
    Ok(FullOutcome {
        outcome: CaseOutcome {
            label: case.label.clone(),
            magnitude: case.config.run.magnitude,
            seed: case.config.run.atmosphere_seed,
            result,
            modal_gain,
            modal_snr_median,
            kl_variance,
            telemetry,
        },
        calibration_s: out.calibration_s,
        calibration_source: out.system.calibration_source,
        psf: rec.psf,
    })
}

/// Telemetry from step `discard` on.
fn after(t: &ModalTelemetry, discard: usize) -> ModalTelemetry {
    let n = t.n_modes;
    let from = (discard * n).min(t.pol.len());
    ModalTelemetry {
        n_modes: n,
        pol: t.pol[from..].to_vec(),
        residual: t.residual[from..].to_vec(),
        measurement: t.measurement[from..].to_vec(),
    }
}

/// Run cases in parallel on the current rayon pool (each loop is single-threaded inside the
/// parallel map; results are in the order of `cases` and do not depend on the thread count).
pub fn run_cases(cases: &[LoopCase], tick: &(dyn Fn() + Sync)) -> Vec<Result<CaseOutcome>> {
    use rayon::prelude::*;
    cases
        .par_iter()
        .map(|c| {
            let r = run_case(c);
            tick();
            r
        })
        .collect()
}

/// [`run_cases`] with a run cache: with `runs`, each case's outcome is kept in
/// `RUNS/case-<hash>.json` (hash of its config, denoiser and recording options; see
/// [`crate::cache::cached`]) and taken from there when present, so a killed experiment resumes
/// where it stopped. Cached outcomes carry no telemetry (the modal gain is kept).
pub fn run_cases_cached(
    cases: &[LoopCase],
    runs: Option<&Path>,
    tick: &(dyn Fn() + Sync),
) -> Vec<Result<CaseOutcome>> {
    use rayon::prelude::*;
    #[derive(Serialize)]
    struct Key<'a> {
        config: &'a ScaoConfig,
        denoise: &'a Option<DenoiseConfig>,
        telemetry: bool,
        kl_modes: Option<usize>,
    }
    cases
        .par_iter()
        .map(|c| {
            let key = Key {
                config: &c.config,
                denoise: &c.denoise,
                telemetry: c.telemetry,
                kl_modes: c.kl_modes,
            };
            let r = crate::cache::cached(runs, "case", &key, || {
                let mut o = run_case(c)?;
                o.telemetry = None;
                Ok(o)
            })
            .map(|mut o: CaseOutcome| {
                o.label = c.label.clone();
                o
            });
            tick();
            r
        })
        .collect()
}

/// Seeds: atmosphere S, noise S + 1.
pub fn with_seed(cfg: &ScaoConfig, seed: u64) -> ScaoConfig {
    let mut c = cfg.clone();
    c.run.atmosphere_seed = seed;
    c.run.noise_seed = seed + 1;
    c
}

/// The filter config of the loop for a denoiser config: the detector keys of the `map` and
/// `gat` models taken from the loop's detector (see [`filter_detector`]).
pub fn loop_filter(loop_cfg: &ScaoConfig, mut d: DenoiseConfig) -> DenoiseConfig {
    d.detector = filter_detector(&loop_cfg.detector);
    d
}

/// One tuned operating point of a loop side (noisy or denoised) at one magnitude.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TunedProfile {
    /// Magnitude it was tuned at.
    pub magnitude: f64,
    /// Controlled modes.
    pub modes: usize,
    /// Slope normalisation.
    pub normalisation: Normalisation,
    /// Denoiser α (denoised side, global α).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub alpha: Option<f64>,
    /// Per-mode α_k of a hybrid profile (one per controlled mode; 0: the noisy frame).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub alpha_modes: Option<Vec<f64>>,
    /// Per-mode integrator gains (OMGI), one per controlled mode.
    pub gains: Vec<f64>,
    /// Validation SR (Maréchal 2.2 µm) on the training seed 1010 (predictive profiles tuned
    /// with several validation seeds: the mean over the seeds 1010, 1020, …).
    pub validation_sr: f64,
    /// Modal gain of the measurement in the last telemetry run.
    #[serde(default)]
    pub modal_gain: f64,
    /// How it was found: `omgi`, `scalar G` (one gain on the Table-2 modes) or `hybrid`.
    #[serde(default)]
    pub method: String,
    /// Denoised side: the filter runs BM3D's Wiener stage (`wiener = true` of the filter
    /// config). Absent: false.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub wiener: bool,
    /// The predictive tuner's candidates (`tetrad tune --predictive-from`): each controller it
    /// validated, the profile's integrator first, with its validation SR; the winner is among
    /// them. Empty for the other tuners.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub candidates: Vec<Candidate>,
    /// A predictive controller that replaces the OMGI integrator (`tetrad tune
    /// --predictive-from`; see [`crate::predictive`]); `gains` stay the profile's OMGI gains.
    /// Absent: the integrator with `gains`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub controller: Option<ControllerConfig>,
}

/// A controller the predictive tuner validated, and its validation SR.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Candidate {
    /// `omgi` (the profile's integrator, whatever its tuner called it), `polc`, `kalman` or
    /// `predictor-N`.
    pub method: String,
    /// Its validation SR (the mean over the validation seeds).
    pub validation_sr: f64,
    /// Its SR on each validation seed (1010, 1020, …), when there were several.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub seed_srs: Vec<f64>,
}

impl Candidate {
    /// A candidate of mean validation SR `sr` and SRs `srs` per seed (kept when several).
    pub fn new(method: &str, sr: f64, srs: &[f64]) -> Self {
        Candidate {
            method: method.into(),
            validation_sr: sr,
            seed_srs: if srs.len() > 1 {
                srs.to_vec()
            } else {
                Vec::new()
            },
        }
    }
}

/// A tuned file: profiles for the noisy and the denoised loop, and the α table and per-mode
/// α_k of the fixed-gain denoised loop (configurations D and E of the control experiment).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TunedFile {
    /// The command that made it.
    pub command: String,
    /// Noisy-loop profiles by magnitude.
    pub noisy: Vec<TunedProfile>,
    /// Denoised-loop profiles by magnitude (the best of every denoised candidate).
    pub paper: Vec<TunedProfile>,
    /// The tuned hybrid (per-mode α_k + OMGI gains) by magnitude, whether or not it won.
    #[serde(default)]
    pub hybrid: Vec<TunedProfile>,
    /// α table by flux for the fixed-gain denoised loop (`[[flux e-, alpha], …]`).
    pub alpha_table: Vec<[f64; 2]>,
    /// Per-mode α_k of the fixed-gain denoised loop, by magnitude.
    pub alpha_modes: Vec<AlphaModes>,
}

/// Per-mode α_k at one magnitude.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AlphaModes {
    /// Magnitude.
    pub magnitude: f64,
    /// α_k (0: the noisy frame), one per Table-2 mode.
    pub alphas: Vec<f64>,
}

/// The shipped tuned profiles of the `vlt-paper` preset (`sim/presets/vlt-paper-tuned.toml`,
/// made by `tetrad tune` on training seeds), compiled in so that the binary finds them from any
/// folder.
pub const VLT_PAPER_TUNED: &str = include_str!("../../sim/presets/vlt-paper-tuned.toml");

impl TunedFile {
    /// The shipped tuned profiles of the `vlt-paper` preset ([`VLT_PAPER_TUNED`]).
    pub fn vlt_paper() -> Result<Self> {
        Self::from_toml_str(
            VLT_PAPER_TUNED,
            Path::new("sim/presets/vlt-paper-tuned.toml"),
        )
    }

    /// Read and check a tuned file (the errors name the file and the key).
    pub fn load(path: &Path) -> Result<Self> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        Self::from_toml_str(&text, path)
    }

    /// Parse and check a tuned file's text (`path` names it in errors).
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self> {
        let f: TunedFile =
            toml::from_str(text).with_context(|| format!("tuned file {}", path.display()))?;
        for (side, list) in [
            ("noisy", &f.noisy),
            ("paper", &f.paper),
            ("hybrid", &f.hybrid),
        ] {
            for (i, p) in list.iter().enumerate() {
                if let Some(a) = &p.alpha_modes {
                    if a.len() != p.modes {
                        bail!(
                            "tuned file {}: {side}[{i}] (magnitude {}): {} alpha_modes for {} modes",
                            path.display(),
                            p.magnitude,
                            a.len(),
                            p.modes
                        );
                    }
                    if let Some((k, x)) = first_invalid(a) {
                        bail!(
                            "tuned file {}: {side}[{i}].alpha_modes[{k}] must be finite and ≥ 0, got {x}",
                            path.display()
                        );
                    }
                }
                if p.gains.len() != p.modes {
                    bail!(
                        "tuned file {}: {side}[{i}] (magnitude {}): {} gains for {} modes",
                        path.display(),
                        p.magnitude,
                        p.gains.len(),
                        p.modes
                    );
                }
                if let Some((k, g)) = first_invalid(&p.gains) {
                    bail!(
                        "tuned file {}: {side}[{i}].gains[{k}] must be finite and ≥ 0, got {g}",
                        path.display()
                    );
                }
                if let Some(c) = &p.controller {
                    crate::predictive::validate_controller(c).with_context(|| {
                        format!("tuned file {}: {side}[{i}].controller", path.display())
                    })?;
                    if let Some(n) = crate::predictive::controller_modes(c)
                        && n != p.modes
                    {
                        bail!(
                            "tuned file {}: {side}[{i}].controller (magnitude {}) has {n} modes for {} modes",
                            path.display(),
                            p.magnitude,
                            p.modes
                        );
                    }
                }
            }
        }
        Ok(f)
    }

    /// The profile of a side nearest to `magnitude`.
    pub fn profile(&self, denoised: bool, magnitude: f64) -> Option<&TunedProfile> {
        let list = if denoised { &self.paper } else { &self.noisy };
        nearest(list, magnitude, |p| p.magnitude)
    }

    /// The hybrid profile nearest to `magnitude`.
    pub fn hybrid_at(&self, magnitude: f64) -> Option<&TunedProfile> {
        nearest(&self.hybrid, magnitude, |p| p.magnitude)
    }

    /// Per-mode α_k nearest to `magnitude`.
    pub fn alpha_modes_at(&self, magnitude: f64) -> Option<&AlphaModes> {
        nearest(&self.alpha_modes, magnitude, |a| a.magnitude)
    }
}

/// The first value (index, value) that is not finite and ≥ 0.
fn first_invalid(v: &[f64]) -> Option<(usize, f64)> {
    v.iter()
        .copied()
        .enumerate()
        .find(|(_, x)| !(x.is_finite() && *x >= 0.0))
}

/// The entry of `list` whose magnitude is nearest to `magnitude`.
fn nearest<T>(list: &[T], magnitude: f64, mag: impl Fn(&T) -> f64) -> Option<&T> {
    list.iter().min_by(|a, b| {
        (mag(a) - magnitude)
            .abs()
            .total_cmp(&(mag(b) - magnitude).abs())
    })
}

/// Apply a tuned profile to a loop (and its denoiser).
pub fn apply_profile(cfg: &mut ScaoConfig, denoise: Option<&mut DenoiseConfig>, p: &TunedProfile) {
    cfg.control.modes = Some(p.modes);
    cfg.control.normalisation = p.normalisation;
    cfg.control.controller = match &p.controller {
        Some(c) => c.clone(),
        None => ControllerConfig::Gains {
            gains: p.gains.clone(),
        },
    };
    if let Some(d) = denoise {
        // a profile tuned with the Wiener stage turns it on; one from before the key (or
        // without the stage) leaves the filter config's setting
        if p.wiener {
            d.wiener = true;
        }
        if let Some(a) = &p.alpha_modes {
            d.alpha_scheme = AlphaSchemeConfig::PerMode { alphas: a.clone() };
        } else if let Some(a) = p.alpha {
            d.alpha = a;
            d.alpha_scheme = AlphaSchemeConfig::Global;
        }
    }
}

/// Options of [`tune`].
#[derive(Clone, Debug)]
pub struct TuneOptions {
    /// Magnitudes.
    pub mags: Vec<f64>,
    /// Loop steps of every training run.
    pub iterations: usize,
    /// Steps discarded.
    pub discard: usize,
    /// Candidate α of the denoised loop.
    pub alphas: Vec<f64>,
    /// Candidate settings of the filter's Wiener stage (`wiener`) of the denoised OMGI chains,
    /// each with every α; the scalar-gain candidates take the winner's, the hybrid the filter
    /// config's own.
    pub wiener: Vec<bool>,
    /// Normalisations tried for the noisy loop (the denoised loop uses the noisy winner).
    pub normalisations: Vec<Normalisation>,
    /// Modes reconstructed in the telemetry runs: this factor × Table 2 (at least 30).
    pub mode_factor: f64,
    /// Gains below this are cut: the controlled modes end at the last mode above it.
    pub gain_floor: f64,
    /// Scalar gains tried on the noisy loop (Table-2 modes).
    pub noisy_gains: Vec<f64>,
    /// Scalar gains tried on the denoised loop (Table-2 modes).
    pub paper_gains: Vec<f64>,
}

/// Telemetry seed of the tuning runs.
pub const TUNE_SEED: u64 = 1000;
/// Validation seed of the tuning runs.
pub const VALIDATION_SEED: u64 = 1010;

/// OMGI gains from a case's telemetry (errors name the case).
fn omgi(case: &CaseOutcome, delay: usize) -> Result<Vec<OmgiMode>> {
    let t = case
        .telemetry
        .as_ref()
        .with_context(|| format!("{}: no telemetry", case.label))?;
    OmgiParams {
        delay,
        segment: 256,
    }
    .check()
    .and_then(|omgi| omgi.fit(t))
    .with_context(|| format!("{}: OMGI", case.label))
}

/// The number of modes of the loop's modal basis.
pub fn modes_available(cfg: &ScaoConfig) -> Result<usize> {
    let mut c = cfg.clone();
    c.control.modes = Some(1);
    c.control.controller = ControllerConfig::Integrator;
    Ok(crate::run::system(&c)
        .context("building the loop's modal basis")?
        .n_modes_available)
}

/// The number of controlled modes from OMGI gains: up to the last gain above the floor.
pub fn modes_from_gains(gains: &[f64], floor: f64) -> usize {
    gains.iter().rposition(|g| *g > floor).map_or(1, |i| i + 1)
}

/// A candidate chain of the tuning: telemetry run at the fixed-gain loop (wide reconstructor),
/// OMGI, a second telemetry run with those gains, OMGI again, cut the modes, validate. Returns
/// the profile and the OMGI result of every mode of the wide reconstructor (second pass).
fn tune_chain(
    base: &ScaoConfig,
    denoise: Option<&DenoiseConfig>,
    normalisation: Normalisation,
    opts: &TuneOptions,
    label: &str,
) -> Result<(TunedProfile, Vec<OmgiMode>)> {
    let mag = base.run.magnitude;
    let t2 = paper_modes(mag, base.telescope.frequency);
    let wide = ((t2 as f64 * opts.mode_factor).round() as usize).max(30);
    let mut cfg = with_seed(base, TUNE_SEED);
    cfg.control.normalisation = normalisation;
    let sys_modes = wide.min(modes_available(base)?);
    let gains0: Vec<f64> = (0..sys_modes)
        .map(|k| if k < t2 { base.control.gain } else { 0.0 })
        .collect();
    cfg.control.modes = Some(sys_modes);
    cfg.control.controller = ControllerConfig::Gains { gains: gains0 };
    let case = |cfg: ScaoConfig, tag: &str, telemetry: bool| LoopCase {
        label: format!("tune {label} mag {mag} {tag}"),
        config: cfg,
        denoise: denoise.cloned(),
        telemetry,
        kl_modes: None,
    };
    let delay = base.control.delay;
    let first = run_case(&case(cfg.clone(), "telemetry 1", true))?;
    let g1: Vec<f64> = omgi(&first, delay)?.iter().map(|m| m.gain).collect();
    cfg.control.controller = ControllerConfig::Gains { gains: g1 };
    let second = run_case(&case(cfg.clone(), "telemetry 2", true))?;
    let modes2 = omgi(&second, delay)?;
    let g2: Vec<f64> = modes2.iter().map(|m| m.gain).collect();
    let modes = modes_from_gains(&g2, opts.gain_floor);
    let gains = g2[..modes].to_vec();
    let mut val = with_seed(&cfg, VALIDATION_SEED);
    val.control.modes = Some(modes);
    val.control.controller = ControllerConfig::Gains {
        gains: gains.clone(),
    };
    let v = run_case(&case(val, "validation", false))?;
    Ok((
        TunedProfile {
            magnitude: mag,
            modes,
            normalisation,
            alpha: denoise.map(|d| d.alpha),
            alpha_modes: None,
            gains,
            validation_sr: v.result.sr_marechal_2200nm,
            modal_gain: second.modal_gain.unwrap_or(f64::NAN),
            method: "omgi".into(),
            wiener: denoise.is_some_and(|d| d.wiener),
            candidates: Vec::new(),
            controller: None,
        },
        modes2,
    ))
}

/// A validation run of the fixed-gain loop with one gain on the Table-2 modes.
fn scalar_candidate(
    base: &ScaoConfig,
    denoise: Option<&DenoiseConfig>,
    normalisation: Normalisation,
    gain: f64,
) -> Result<TunedProfile> {
    let mag = base.run.magnitude;
    let t2 = paper_modes(mag, base.telescope.frequency);
    let mut cfg = with_seed(base, VALIDATION_SEED);
    cfg.control.normalisation = normalisation;
    cfg.control.modes = Some(t2);
    cfg.control.controller = ControllerConfig::Gains {
        gains: vec![gain; t2],
    };
    let v = run_case(&LoopCase {
        label: format!("tune scalar {gain} mag {mag}"),
        config: cfg,
        denoise: denoise.cloned(),
        telemetry: true,
        kl_modes: None,
    })?;
    Ok(TunedProfile {
        magnitude: mag,
        modes: v.result.modes,
        normalisation,
        alpha: denoise.map(|d| d.alpha),
        alpha_modes: None,
        gains: vec![gain; v.result.modes],
        validation_sr: v.result.sr_marechal_2200nm,
        modal_gain: v.modal_gain.unwrap_or(f64::NAN),
        method: format!("scalar {gain}"),
        wiener: denoise.is_some_and(|d| d.wiener),
        candidates: Vec::new(),
        controller: None,
    })
}

/// The tuned hybrid of one magnitude: for every mode, the candidate (noisy, or denoised at one
/// of the α) whose OMGI-modelled residual is the lowest, with its OMGI gain; the disturbance is
/// the same in every candidate's telemetry (same seed), only the sensitivity and the noise
/// differ. Then validated like the others.
fn hybrid_candidate(
    base: &ScaoConfig,
    denoise: &DenoiseConfig,
    normalisation: Normalisation,
    candidates: &[(f64, &Vec<OmgiMode>)],
    opts: &TuneOptions,
) -> Result<TunedProfile> {
    let mag = base.run.magnitude;
    let (alphas, gains) = hybrid_choice(candidates, opts.gain_floor);
    let modes = gains.len();
    if modes == 0 {
        bail!("hybrid at magnitude {mag}: no candidate");
    }
    let mut cfg = with_seed(base, VALIDATION_SEED);
    cfg.control.normalisation = normalisation;
    cfg.control.modes = Some(modes);
    cfg.control.controller = ControllerConfig::Gains {
        gains: gains.clone(),
    };
    let d = DenoiseConfig {
        alpha_scheme: AlphaSchemeConfig::PerMode {
            alphas: alphas.clone(),
        },
        ..denoise.clone()
    };
    let v = run_case(&LoopCase {
        label: format!("tune hybrid mag {mag}"),
        config: cfg,
        denoise: Some(d),
        telemetry: true,
        kl_modes: None,
    })?;
    Ok(TunedProfile {
        magnitude: mag,
        modes,
        normalisation,
        alpha: None,
        alpha_modes: Some(alphas),
        gains,
        validation_sr: v.result.sr_marechal_2200nm,
        modal_gain: v.modal_gain.unwrap_or(f64::NAN),
        method: "hybrid".into(),
        wiener: denoise.wiener,
        candidates: Vec::new(),
        controller: None,
    })
}

/// The per-mode choice of the hybrid: for every mode (up to the shortest candidate) the
/// candidate `(α, OMGI modes)` of the lowest modelled residual, its α (0: noisy) and its
/// gain; the list ends at the last gain above `floor` (at least one mode when there is one).
pub fn hybrid_choice(candidates: &[(f64, &Vec<OmgiMode>)], floor: f64) -> (Vec<f64>, Vec<f64>) {
    let n = candidates.iter().map(|c| c.1.len()).min().unwrap_or(0);
    let (mut alphas, mut gains): (Vec<f64>, Vec<f64>) = (0..n)
        .filter_map(|k| {
            candidates
                .iter()
                .min_by(|a, b| a.1[k].residual_var.total_cmp(&b.1[k].residual_var))
                .map(|best| (best.0, best.1[k].gain))
        })
        .unzip();
    if n > 0 {
        let modes = modes_from_gains(&gains, floor);
        alphas.truncate(modes);
        gains.truncate(modes);
    }
    (alphas, gains)
}

/// Keep, per magnitude, the profile of the best validation SR.
fn best_per_magnitude(list: impl IntoIterator<Item = TunedProfile>) -> Vec<TunedProfile> {
    let mut best: Vec<TunedProfile> = Vec::new();
    for p in list {
        match best.iter_mut().find(|q| q.magnitude == p.magnitude) {
            Some(q) if q.validation_sr >= p.validation_sr => {}
            Some(q) => *q = p,
            None => best.push(p),
        }
    }
    best
}

/// Tune the noisy and the denoised loop at every magnitude on training seeds, and the α table
/// and per-mode α_k of the fixed-gain denoised loop. `tick` is called after each chain or run.
///
/// Per magnitude and side the candidates are the OMGI chains (noisy: each normalisation;
/// denoised: each α with the noisy winner's normalisation), fixed scalar gains on the Table-2
/// modes (`noisy_gains`, `paper_gains`), and for the denoised side the tuned hybrid (per-mode
/// α_k and OMGI gain from the OMGI chains; not with a loop-mode filter, which takes no per-mode
/// α scheme). The best validation SR wins.
pub fn tune(
    base: &ScaoConfig,
    denoise: &DenoiseConfig,
    opts: &TuneOptions,
    command: String,
    tick: &(dyn Fn() + Sync),
) -> Result<TunedFile> {
    use rayon::prelude::*;
    if opts.mags.is_empty() || opts.alphas.is_empty() || opts.normalisations.is_empty() {
        bail!("tune: needs at least one magnitude, one α and one normalisation");
    }
    let at = |m: f64| {
        let mut c = base.clone();
        c.run.magnitude = m;
        c.run.iterations = opts.iterations;
        c.run.discard = opts.discard;
        c
    };
    let den_at = |cfg: &ScaoConfig, a: f64, wiener: bool| {
        loop_filter(
            cfg,
            DenoiseConfig {
                alpha: a,
                wiener,
                ..denoise.clone()
            },
        )
    };
    let wiener: Vec<bool> = if opts.wiener.is_empty() {
        vec![denoise.wiener]
    } else {
        opts.wiener.clone()
    };
    if wiener.contains(&true) {
        // a filter the Wiener stage cannot take fails here, not after the noisy chains
        DenoiseConfig {
            wiener: true,
            ..denoise.clone()
        }
        .validate()
        .context("--wiener true: the filter config")?;
    }
    // noisy OMGI chains: magnitude × normalisation
    let noisy_jobs: Vec<(f64, Normalisation)> = opts
        .mags
        .iter()
        .flat_map(|&m| opts.normalisations.iter().map(move |&n| (m, n)))
        .collect();
    let noisy: Vec<(TunedProfile, Vec<OmgiMode>)> = noisy_jobs
        .par_iter()
        .map(|&(m, n)| {
            let r = tune_chain(&at(m), None, n, opts, "noisy");
            tick();
            r
        })
        .collect::<Result<_>>()?;
    let noisy_omgi = best_per_magnitude(noisy.iter().map(|c| c.0.clone()));
    // denoised OMGI chains: magnitude × Wiener stage × α with the noisy winner's normalisation
    let den_jobs: Vec<(f64, f64, bool, Normalisation)> = noisy_omgi
        .iter()
        .flat_map(|p| {
            let wiener = &wiener;
            wiener.iter().flat_map(move |&w| {
                opts.alphas
                    .iter()
                    .map(move |&a| (p.magnitude, a, w, p.normalisation))
            })
        })
        .collect();
    let den: Vec<(TunedProfile, Vec<OmgiMode>)> = den_jobs
        .par_iter()
        .map(|&(m, a, w, n)| {
            let cfg = at(m);
            let label = if w {
                format!("paper α {a} wiener")
            } else {
                format!("paper α {a}")
            };
            let r = tune_chain(&cfg, Some(&den_at(&cfg, a, w)), n, opts, &label);
            tick();
            r
        })
        .collect::<Result<_>>()?;
    let paper_omgi = best_per_magnitude(den.iter().map(|c| c.0.clone()));
    // scalar-gain candidates and the hybrids
    enum Job {
        Scalar(f64, Option<(f64, bool)>, Normalisation, f64),
        Hybrid(f64, Normalisation),
    }
    let mut jobs = Vec::new();
    for p in &noisy_omgi {
        for &g in &opts.noisy_gains {
            jobs.push(Job::Scalar(p.magnitude, None, p.normalisation, g));
        }
        let best = paper_omgi.iter().find(|q| q.magnitude == p.magnitude);
        let best_alpha = best.and_then(|q| q.alpha);
        let best_wiener = best.map_or(denoise.wiener, |q| q.wiener);
        let mut alphas = vec![1.75];
        if let Some(a) = best_alpha.filter(|a| *a != 1.75) {
            alphas.push(a);
        }
        for a in alphas {
            for &g in &opts.paper_gains {
                jobs.push(Job::Scalar(
                    p.magnitude,
                    Some((a, best_wiener)),
                    p.normalisation,
                    g,
                ));
            }
        }
        // the hybrid runs a per-mode α scheme, which the loop mode does not take
        if denoise.loop_config().is_none() {
            jobs.push(Job::Hybrid(p.magnitude, p.normalisation));
        }
    }
    let extra: Vec<(bool, TunedProfile)> = jobs
        .par_iter()
        .map(|job| {
            let r = match job {
                Job::Scalar(m, a, n, g) => {
                    let cfg = at(*m);
                    let d = a.map(|(a, w)| den_at(&cfg, a, w));
                    scalar_candidate(&cfg, d.as_ref(), *n, *g).map(|p| (a.is_some(), p))
                }
                Job::Hybrid(m, n) => {
                    let cfg = at(*m);
                    let mut cands: Vec<(f64, &Vec<OmgiMode>)> = noisy
                        .iter()
                        .filter(|c| c.0.magnitude == *m && c.0.normalisation == *n)
                        .map(|c| (0.0, &c.1))
                        .collect();
                    // per-mode α over one filter: the chains with the config's own Wiener
                    // setting
                    cands.extend(
                        den.iter()
                            .filter(|c| c.0.magnitude == *m && c.0.wiener == denoise.wiener)
                            .map(|c| (c.0.alpha.unwrap_or(0.0), &c.1)),
                    );
                    hybrid_candidate(&cfg, denoise, *n, &cands, opts).map(|p| (true, p))
                }
            };
            tick();
            r
        })
        .collect::<Result<_>>()?;
    let hybrid: Vec<TunedProfile> = extra
        .iter()
        .filter(|(_, p)| p.method == "hybrid")
        .map(|(_, p)| p.clone())
        .collect();
    let noisy_best = best_per_magnitude(
        noisy_omgi
            .into_iter()
            .chain(extra.iter().filter(|(d, _)| !d).map(|(_, p)| p.clone())),
    );
    let paper_best = best_per_magnitude(
        paper_omgi
            .into_iter()
            .chain(extra.iter().filter(|(d, _)| *d).map(|(_, p)| p.clone())),
    );
    // fixed-gain loops (gain 0.4, Table 2) at every α and noisy, on the validation seed: the
    // best α by SR (the α table) and the per-mode α_k by residual variance per mode
    let mut fixed: Vec<LoopCase> = Vec::new();
    for &m in &opts.mags {
        let cfg = with_seed(&at(m), VALIDATION_SEED);
        let t2 = paper_modes(m, cfg.telescope.frequency);
        fixed.push(LoopCase {
            label: format!("fixed mag {m} noisy"),
            config: cfg.clone(),
            denoise: None,
            telemetry: false,
            kl_modes: Some(t2),
        });
        for &a in &opts.alphas {
            fixed.push(LoopCase {
                label: format!("fixed mag {m} α {a}"),
                config: cfg.clone(),
                denoise: Some(den_at(&cfg, a, denoise.wiener)),
                telemetry: false,
                kl_modes: Some(t2),
            });
        }
    }
    let fixed_out: Vec<CaseOutcome> = run_cases(&fixed, tick).into_iter().collect::<Result<_>>()?;
    let per_mag = 1 + opts.alphas.len();
    let mut alpha_table = Vec::new();
    let mut alpha_modes = Vec::new();
    for (i, &m) in opts.mags.iter().enumerate() {
        let group = &fixed_out[i * per_mag..(i + 1) * per_mag];
        // best α by SR among the denoised runs
        let (best, _) = group[1..]
            .iter()
            .enumerate()
            .map(|(j, o)| (opts.alphas[j], o.result.sr_marechal_2200nm))
            .fold((opts.alphas[0], f64::NEG_INFINITY), |acc, x| {
                if x.1 > acc.1 { x } else { acc }
            });
        let flux = group[0].result.photons_per_frame_mean;
        alpha_table.push([flux, best]);
        // α_k: the candidate (0 = noisy) with the lowest residual variance of mode k
        let candidates: Vec<(f64, &Vec<f64>)> = std::iter::once(0.0)
            .chain(opts.alphas.iter().copied())
            .zip(group.iter().filter_map(|o| o.kl_variance.as_ref()))
            .collect();
        let nk = candidates.first().map_or(0, |c| c.1.len());
        let alphas: Vec<f64> = (0..nk)
            .map(|k| {
                candidates
                    .iter()
                    .min_by(|a, b| a.1[k].total_cmp(&b.1[k]))
                    .map_or(0.0, |c| c.0)
            })
            .collect();
        alpha_modes.push(AlphaModes {
            magnitude: m,
            alphas,
        });
    }
    // the table by flux must increase: flux falls with magnitude
    alpha_table.sort_by(|a, b| a[0].total_cmp(&b[0]));
    alpha_table.dedup_by(|a, b| a[0] == b[0]);
    Ok(TunedFile {
        command,
        noisy: noisy_best,
        paper: paper_best,
        hybrid,
        alpha_table,
        alpha_modes,
    })
}

/// Linear interpolation of the magnitude where a decreasing-with-magnitude curve crosses
/// `level` (the first crossing from the bright end); None when it never does on the grid.
pub fn limiting_magnitude(points: &[(f64, f64)], level: f64) -> Option<f64> {
    for w in points.windows(2) {
        let ((m0, s0), (m1, s1)) = (w[0], w[1]);
        if s0 >= level && s1 < level {
            return Some(m0 + (m1 - m0) * (s0 - level) / (s0 - s1));
        }
    }
    None
}

/// `--alpha-scheme global|table:FILE|per-mode:FILE`: FILE holds the scheme's keys (`by` and
/// `points` of a table, `alphas` of a per-mode scheme). Errors name the file, key and value.
pub fn parse_alpha_scheme(spec: &str) -> Result<AlphaSchemeConfig> {
    let (kind, file) = match spec.split_once(':') {
        Some((k, f)) => (k, Some(f)),
        None => (spec, None),
    };
    let kind = match (kind, file) {
        ("global", None) => return Ok(AlphaSchemeConfig::Global),
        ("table", Some(_)) => "table",
        ("per-mode" | "per_mode", Some(_)) => "per_mode",
        _ => bail!("--alpha-scheme: expected global, table:FILE or per-mode:FILE, got '{spec}'"),
    };
    let path = Path::new(file.unwrap_or_default());
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let table: toml::Table =
        toml::from_str(&text).with_context(|| format!("α scheme file {}", path.display()))?;
    if table.contains_key("kind") {
        bail!(
            "α scheme file {}: key 'kind' is given by --alpha-scheme ({kind}), remove it",
            path.display()
        );
    }
    AlphaSchemeConfig::from_toml_str(&format!("kind = \"{kind}\"\n{text}"))
        .with_context(|| format!("α scheme file {}", path.display()))
}

/// A gains file: `gains = [...]`, one finite gain ≥ 0 per controlled mode.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct GainsFile {
    gains: Vec<f64>,
}

/// What `--controller` asked for.
#[derive(Clone, Debug, PartialEq)]
pub enum ControllerChoice {
    /// A controller of the loop config.
    Config(ControllerConfig),
    /// OMGI: per-mode gains from a training run (seed 1000) of the same loop.
    Omgi,
    /// A predictive controller fitted from training runs (seed 1000) of the same loop
    /// ([`crate::predictive::fit_for_loop`]).
    Fit(crate::predictive::PredictiveKind),
}

/// `--controller integrator|gains:FILE|omgi|close[:FILE]|polc[:FILE]|kalman[:FILE]|
/// predictor[-N][:FILE]|predictor[-N]-online` (FILE of `close`: its keys, see [`tetrad_sim::control::CloseConfig`];
/// of the predictive controllers: their keys, see [`crate::predictive::load_controller`];
/// without a FILE they are fitted from training runs). Errors name the file, key and value.
pub fn parse_controller(spec: &str) -> Result<ControllerChoice> {
    let (kind, file) = match spec.split_once(':') {
        Some((k, f)) => (k, Some(Path::new(f))),
        None => (spec, None),
    };
    let read =
        |p: &Path| std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()));
    Ok(match (kind, file) {
        ("integrator", None) => ControllerChoice::Config(ControllerConfig::Integrator),
        ("omgi", None) => ControllerChoice::Omgi,
        ("gains", Some(p)) => {
            let g: GainsFile =
                toml::from_str(&read(p)?).with_context(|| format!("gains file {}", p.display()))?;
            if g.gains.is_empty() {
                bail!("gains file {}: key 'gains' is empty", p.display());
            }
            if let Some((k, v)) = first_invalid(&g.gains) {
                bail!(
                    "gains file {}: key 'gains[{k}]' must be finite and ≥ 0, got {v}",
                    p.display()
                );
            }
            ControllerChoice::Config(ControllerConfig::Gains { gains: g.gains })
        }
        ("close", None) => ControllerChoice::Config(ControllerConfig::Close(Default::default())),
        ("polc" | "kalman" | "predictor", Some(p)) => {
            ControllerChoice::Config(crate::predictive::load_controller(kind, p)?)
        }
        (k, None) if crate::predictive::PredictiveKind::parse(k).is_some() => {
            ControllerChoice::Fit(
                crate::predictive::PredictiveKind::parse(k)
                    .unwrap_or(crate::predictive::PredictiveKind::Kalman),
            )
        }
        ("close", Some(p)) => {
            let c: tetrad_sim::control::CloseConfig =
                toml::from_str(&read(p)?).with_context(|| format!("CLOSE file {}", p.display()))?;
            c.validate()
                .with_context(|| format!("CLOSE file {}", p.display()))?;
            ControllerChoice::Config(ControllerConfig::Close(c))
        }
        _ => bail!(
            "--controller: expected integrator, gains:FILE, omgi, close[:FILE], polc[:FILE], kalman[:FILE], predictor[-N][:FILE] or predictor[-N]-online, got '{spec}'"
        ),
    })
}

/// OMGI gains for a loop: a telemetry run of the same loop (its controller, modes and
/// denoiser) on the training seed 1000, then per-mode gains for its controlled modes.
pub fn omgi_gains(cfg: &ScaoConfig, denoise: Option<&DenoiseConfig>) -> Result<Vec<f64>> {
    let out = run_case(&LoopCase {
        label: "OMGI training".into(),
        config: with_seed(cfg, TUNE_SEED),
        denoise: denoise.cloned(),
        telemetry: true,
        kl_modes: None,
    })?;
    Ok(omgi(&out, cfg.control.delay)?
        .iter()
        .map(|m| m.gain)
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_predictive_profiles_load_and_apply_their_controller() {
        let shipped = TunedFile::from_toml_str(
            include_str!("../../sim/presets/vlt-paper-predictive.toml"),
            Path::new("vlt-paper-predictive.toml"),
        )
        .unwrap();
        let kalman = shipped
            .noisy
            .iter()
            .find(|p| p.method == "kalman")
            .expect("a Kalman profile");
        let mut cfg = crate::loop_run::load_config("vlt-paper", None).unwrap();
        apply_profile(&mut cfg, None, kalman);
        match &cfg.control.controller {
            ControllerConfig::Kalman(k) => assert_eq!(k.gamma.len(), kalman.modes),
            other => panic!("{other:?}"),
        }
        // a profile whose integrator won keeps its gains
        for p in shipped.noisy.iter().chain(&shipped.paper) {
            assert_eq!(
                p.controller.is_none(),
                !p.method.starts_with("kalman")
                    && !p.method.starts_with("polc")
                    && !p.method.starts_with("predictor"),
                "{}",
                p.method
            );
        }
        // a controller with the wrong mode count is refused, naming the profile
        let mut bad = shipped.clone();
        let i = bad
            .noisy
            .iter()
            .position(|p| p.controller.is_some())
            .unwrap();
        bad.noisy[i].modes += 1;
        bad.noisy[i].gains.push(0.0);
        let text = toml::to_string(&bad).unwrap();
        let e = TunedFile::from_toml_str(&text, Path::new("x.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains(&format!("noisy[{i}].controller")), "{e}");
    }

    #[test]
    fn a_profile_tuned_with_the_wiener_stage_turns_it_on() {
        // the shipped file: every denoised profile won with the Wiener stage, no noisy one has it
        let shipped = TunedFile::from_toml_str(
            include_str!("../../sim/presets/vlt-paper-tuned.toml"),
            Path::new("vlt-paper-tuned.toml"),
        )
        .unwrap();
        assert!(shipped.paper.iter().all(|p| p.wiener));
        assert!(shipped.noisy.iter().all(|p| !p.wiener));
        let mut cfg = crate::loop_run::load_config("vlt-paper", None).unwrap();
        let mut d = DenoiseConfig::default();
        apply_profile(&mut cfg, Some(&mut d), &shipped.paper[3]);
        assert!(d.wiener && d.alpha == shipped.paper[3].alpha.unwrap());
        // a profile from before the key leaves the filter config's setting, either way
        let old = TunedProfile {
            wiener: false,
            ..shipped.paper[3].clone()
        };
        for on in [false, true] {
            let mut d = DenoiseConfig {
                wiener: on,
                ..DenoiseConfig::default()
            };
            apply_profile(&mut cfg, Some(&mut d), &old);
            assert_eq!(d.wiener, on);
        }
        // written only when true
        let text = toml::to_string(&old).unwrap();
        assert!(!text.contains("wiener"));
        assert!(
            toml::to_string(&shipped.paper[3])
                .unwrap()
                .contains("wiener = true")
        );
    }

    #[test]
    fn predictive_candidates_are_written_and_read_back_and_absent_when_empty() {
        let mut file = TunedFile::from_toml_str(
            include_str!("../../sim/presets/vlt-paper-predictive.toml"),
            Path::new("vlt-paper-predictive.toml"),
        )
        .unwrap();
        let p = &mut file.noisy[0];
        // the shipped file lists every candidate with its SR per validation seed (three)
        assert!(
            p.candidates.len() >= 2 && p.candidates.iter().all(|c| c.seed_srs.len() == 3),
            "{:?}",
            p.candidates
        );
        p.candidates.clear();
        assert!(!toml::to_string(p).unwrap().contains("candidates"));
        p.candidates = vec![
            Candidate::new("omgi", 0.5, &[0.5]),
            Candidate::new("kalman", 0.625, &[0.5, 0.75]),
        ];
        // beside the profile's controller table
        assert!(p.controller.is_some());
        let text = toml::to_string(&file).unwrap();
        let back: TunedFile = toml::from_str(&text).unwrap();
        assert_eq!(back, file);
    }

    #[test]
    fn limiting_magnitude_interpolates_the_first_crossing() {
        let pts = [(14.0, 0.7), (15.0, 0.5), (16.0, 0.1), (17.0, 0.0)];
        assert_eq!(limiting_magnitude(&pts, 0.3), Some(15.5));
        assert_eq!(limiting_magnitude(&pts, 0.5), Some(15.0));
        assert_eq!(limiting_magnitude(&pts, 0.9), None);
        assert_eq!(limiting_magnitude(&pts, -0.1), None);
    }

    #[test]
    fn hybrid_takes_each_mode_from_its_lowest_modelled_residual() {
        let mode = |gain: f64, residual_var: f64| OmgiMode {
            gain,
            gamma: 1.0,
            noise_var: 0.0,
            open_loop_var: 1.0,
            residual_var,
        };
        let noisy = vec![
            mode(0.5, 1.0),
            mode(0.3, 3.0),
            mode(0.0, 1.0),
            mode(0.0, 1.0),
        ];
        let den = vec![
            mode(0.9, 2.0),
            mode(0.7, 2.0),
            mode(0.4, 0.5),
            mode(0.001, 0.9),
        ];
        let (a, g) = hybrid_choice(&[(0.0, &noisy), (1.75, &den)], 0.01);
        // mode 3: the denoised candidate is lower but its gain is under the floor: cut
        assert_eq!(a, vec![0.0, 1.75, 1.75]);
        assert_eq!(g, vec![0.5, 0.7, 0.4]);
        assert_eq!(hybrid_choice(&[], 0.01), (vec![], vec![]));
    }

    #[test]
    fn modes_end_at_the_last_gain_above_the_floor() {
        assert_eq!(modes_from_gains(&[0.5, 0.3, 0.0, 0.2, 0.001], 0.01), 4);
        assert_eq!(modes_from_gains(&[0.0, 0.0], 0.01), 1);
    }
}
