//! `tetrad experiment headroom`: how much any processing of a frame can gain, mode by mode, at
//! the operating points of the loop a user would run without a denoiser.
//!
//! At each magnitude the study runs the noisy loop with tuned per-mode gains (**B**: the
//! `noisy` profile of `sim/presets/vlt-paper-tuned.toml`, its modes and normalisation) on a
//! training seed (≥ 1000), recording every frame after the discarded steps, the modal
//! telemetry and the residual OPD at `states` evenly spaced steps. Then:
//!
//! - **bounds** ([`tetrad_sim::bounds`]): at each sampled state the Fisher information of the
//!   frame for B's controlled modes (flux a nuisance), the Cramér–Rao bound `(J⁻¹)ₖₖ` and the
//!   Bayesian bound `((J + C⁻¹)⁻¹)ₖₖ` with `C` the diagonal of the closed-loop residual's modal
//!   covariance at that magnitude; both averaged over the states;
//! - **estimators** on the same frames, in order: the loop's slope least squares on the noisy
//!   frames, the pixel-domain weighted least squares about the flat-wavefront operating point
//!   (flux a nuisance) and about the states' mean operating point, the paper's filter (hard
//!   threshold, α 1.75 and 1.0, per frame), its `soft` and `garrote` shrinkages (α 1.75, 1.0 soft)
//!   and its fast loop mode (spatio-temporal groups of 3 frames, one translation per frame,
//!   matches kept 6 frames), BM3D's Wiener stage after the hard threshold (α 1.0 and 1.75),
//!   then any further filter configs of `extra_filters`, the filters followed by the loop's
//!   slopes; per mode the sensitivity `γₖ = Σ m e / Σ e²`, the error of
//!   the unbiased-equivalent estimate `Var(mₖ − γₖ eₖ) / γₖ²` (comparable with the CRB) and the
//!   **modal SNR** `γₖ² Var(eₖ) / Var(mₖ − γₖ eₖ)`;
//! - **SR ceilings under OMGI control**: per mode the OMGI-optimal residual
//!   ([`tetrad_sim::control::omgi_gain`]) of the mode's true disturbance with white measurement
//!   noise at the level of the noisy measurement, of the best denoiser, of the CRB and of the
//!   Bayesian bound, summed with the part of the residual outside the controlled modes (from B's
//!   run) to a Maréchal SR at 2.2 µm. Checked against loops: B's own run, a loop through the
//!   best denoiser and a loop measuring with the pixel WLS (`control.measurement =
//!   "pixel-wls"`), each with OMGI gains fitted to its measurement on B's states.
//!
//! The Bayesian bound assumes a Gaussian prior with the residual's variance, independent modes
//! and no time correlation: it bounds single-frame estimators that know the residual's spatial
//! statistics; what the time evolution adds is the predictive-control work.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use ndarray::ArrayView2;
use serde::{Deserialize, Serialize};
use tetrad_denoise::{DenoiseConfig, Shrinkage};
use tetrad_sim::bounds::{Flux, PixelWls};
use tetrad_sim::closed_loop::{RunContext, StepView};
use tetrad_sim::control::omgi_gain;
use tetrad_sim::{
    ControllerConfig, FrameProcessor, Measurement, Observer, Processed, RunOptions, RunStart,
    ScaoConfig, SimError,
};

use crate::control::{TunedFile, apply_profile, loop_filter};
use crate::npy::write_bytes_atomic;
use crate::progress::Progress;

/// The tuned profiles the study's loops use (compiled in).
const TUNED: &str = include_str!("../../sim/presets/vlt-paper-tuned.toml");

/// The science wavelength of the Maréchal SR (m).
const SCIENCE: f64 = 2.2e-6;

/// The study's parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Headroom {
    /// Guide-star magnitudes.
    pub mags: Vec<f64>,
    /// Loop steps per magnitude.
    pub iterations: usize,
    /// Steps discarded before recording.
    pub discard: usize,
    /// Operating points (residual states) per magnitude for the bounds.
    pub states: usize,
    /// Seed (atmosphere S, noise S + 1); training seeds only (≥ 1000).
    pub seed: u64,
    /// Run the check loop through the best denoiser under its OMGI gains.
    pub check_loops: bool,
    /// Further frame processors scored beside the built-in ones (`--filter NAME=FILE`): any
    /// filter config, e.g. a `kl:` whole-frame KL basis; the loop's detector keys are set on
    /// them as on the others. Left out of the JSON when empty.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub extra_filters: Vec<NamedFilter>,
}

/// A named filter config scored by the study.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NamedFilter {
    /// Name in the tables.
    pub name: String,
    /// The filter config.
    pub config: DenoiseConfig,
}

impl Default for Headroom {
    fn default() -> Self {
        Headroom {
            mags: vec![14.0, 15.0, 15.5, 16.0, 16.5],
            iterations: 1000,
            discard: 200,
            states: 16,
            seed: 1000,
            check_loops: true,
            extra_filters: Vec::new(),
        }
    }
}

/// One estimator's per-mode statistics on the recorded frames.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EstimatorStats {
    /// Name.
    pub name: String,
    /// Whether it is a denoiser (a candidate for "the best denoiser").
    pub denoiser: bool,
    /// Sensitivity γₖ per mode.
    pub gamma: Vec<f64>,
    /// Error of the unbiased-equivalent estimate per mode, `Var(m − γe)/γ²` (m²).
    pub error: Vec<f64>,
    /// Modal SNR per mode, `γ² Var(e) / Var(m − γe)`.
    pub snr: Vec<f64>,
    /// Wall ms per frame of the estimator (frame processing and measurement).
    pub ms_per_frame: f64,
}

/// An SR ceiling under OMGI control.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Ceiling {
    /// Whose noise (`noisy`, the best denoiser's name, `CRB`, `Bayesian`).
    pub noise: String,
    /// Modelled residual RMS (nm), the uncontrolled part included.
    pub residual_nm: f64,
    /// Maréchal SR at 2.2 µm.
    pub sr: f64,
}

/// The study at one magnitude.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MagnitudeHeadroom {
    /// Guide-star magnitude.
    pub magnitude: f64,
    /// Photons per frame.
    pub photons: f64,
    /// B's controlled modes (the modes of every per-mode vector).
    pub modes: usize,
    /// B's normalisation.
    pub normalisation: String,
    /// Frames the estimators were scored on.
    pub frames: usize,
    /// Operating points the bounds were averaged over.
    pub states: usize,
    /// Closed-loop residual variance per mode (m², the prior of the Bayesian bound).
    pub residual_var: Vec<f64>,
    /// Cramér–Rao bound per mode, mean over the states (m²).
    pub crb: Vec<f64>,
    /// Bayesian bound per mode, mean over the states (m²).
    pub bayesian: Vec<f64>,
    /// The estimators.
    pub estimators: Vec<EstimatorStats>,
    /// The best denoiser: the one of the highest SR ceiling.
    pub best_denoiser: String,
    /// SR ceilings under OMGI control: one per estimator (in order), then the CRB's and the
    /// Bayesian bound's.
    pub ceilings: Vec<Ceiling>,
    /// B's simulated SR on this run.
    pub loop_sr: f64,
    /// The best denoiser's simulated SR under its OMGI gains (when run).
    pub best_denoiser_loop_sr: Option<f64>,
    /// The simulated SR of the loop measuring with the pixel WLS under its OMGI gains (when
    /// run).
    pub pixel_wls_loop_sr: Option<f64>,
    /// Seconds of the bounds (operating points and Fisher informations).
    pub bounds_s: f64,
}

/// The study's result.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HeadroomReport {
    /// The parameters.
    pub study: Headroom,
    /// One entry per magnitude.
    pub magnitudes: Vec<MagnitudeHeadroom>,
}

/// The residual OPD at chosen steps.
struct StateSampler {
    steps: Vec<usize>,
    residuals: Vec<Vec<f64>>,
}

impl Observer for StateSampler {
    fn begin(&mut self, _run: &RunContext<'_>) -> Result<(), SimError> {
        self.residuals.clear();
        Ok(())
    }
    fn observe(&mut self, s: &StepView<'_>) {
        if self.steps.binary_search(&s.step).is_ok() {
            self.residuals.push(s.residual.to_vec());
        }
    }
}

/// How an estimator measures a frame.
enum Measure {
    /// The loop's slopes and reconstructor.
    Slopes,
    /// The pixel-domain WLS.
    Wls(Box<PixelWls>),
    /// The loop's frame processor of a filter config (per frame, or its loop mode), then the
    /// loop's slopes.
    Processor(Box<dyn FrameProcessor>),
}

/// Per-mode γ, unbiased-equivalent error and SNR of measurements `m` against the truth `e`
/// (both `[frames][modes]`), as the loop's telemetry gives them
/// ([`tetrad_sim::control::mode_quality`]).
fn mode_stats(m: &[f64], e: &[f64], n: usize) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let q = tetrad_sim::control::mode_quality(m, e, n);
    (
        q.iter().map(|x| x.gamma).collect(),
        q.iter().map(|x| x.referred_error()).collect(),
        q.iter().map(|x| x.snr()).collect(),
    )
}

fn variance(x: &[f64]) -> f64 {
    if x.len() < 2 {
        return 0.0;
    }
    let m = x.iter().sum::<f64>() / x.len() as f64;
    x.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / (x.len() - 1) as f64
}

fn marechal(rms_m: f64) -> f64 {
    (-(2.0 * std::f64::consts::PI * rms_m / SCIENCE).powi(2)).exp()
}

/// The fast loop mode of the study (spatio-temporal groups of 3 frames, one translation per
/// frame, matches kept 6 frames, σ̂ every 20).
fn fast_loop(base: DenoiseConfig) -> DenoiseConfig {
    DenoiseConfig {
        temporal: Some(3),
        loop_rotate: true,
        loop_refresh: Some(6),
        loop_sigma_refresh: Some(20),
        ..base
    }
}

impl Headroom {
    /// Check the parameters.
    pub fn check(&self) -> Result<()> {
        if self.mags.is_empty() {
            bail!("--mags: give at least one magnitude");
        }
        if self.seed < crate::learned::EVAL_SEED_LIMIT {
            bail!(
                "--seed {}: the study runs on training seeds (≥ {}), so that the evaluation \
                 seeds stay unseen",
                self.seed,
                crate::learned::EVAL_SEED_LIMIT
            );
        }
        if self.discard >= self.iterations || self.iterations - self.discard < 50 {
            bail!(
                "--iterations {} and --discard {}: at least 50 recorded steps are needed",
                self.iterations,
                self.discard
            );
        }
        if self.states == 0 || self.states > self.iterations - self.discard {
            bail!("--states must be in 1..={}", self.iterations - self.discard);
        }
        Ok(())
    }

    /// Run the study (on the current thread pool).
    pub fn run(&self, progress: &dyn Progress) -> Result<HeadroomReport> {
        self.check()?;
        let tuned = TunedFile::from_toml_str(TUNED, Path::new("sim/presets/vlt-paper-tuned.toml"))?;
        let mut magnitudes = Vec::new();
        for &g in &self.mags {
            magnitudes.push(self.at(g, &tuned, progress)?);
        }
        Ok(HeadroomReport {
            study: self.clone(),
            magnitudes,
        })
    }

    fn at(&self, g: f64, tuned: &TunedFile, progress: &dyn Progress) -> Result<MagnitudeHeadroom> {
        let label = format!("headroom, magnitude {g}");
        let mut cfg: ScaoConfig = crate::loop_run::load_config("vlt-paper", None)?;
        cfg.run.magnitude = g;
        cfg.run.iterations = self.iterations;
        cfg.run.discard = self.discard;
        cfg.run.atmosphere_seed = self.seed;
        cfg.run.noise_seed = self.seed + 1;
        let profile = tuned
            .profile(false, g)
            .with_context(|| format!("{label}: no noisy profile in the tuned file"))?;
        apply_profile(&mut cfg, None, profile);
        // 1. B's loop: every frame after the discarded steps, the telemetry, the states
        let recorded = self.iterations - self.discard;
        let steps: Vec<usize> = (0..self.states)
            .map(|i| self.discard + (2 * i + 1) * recorded / (2 * self.states))
            .collect();
        let mut sampler = StateSampler {
            steps,
            residuals: Vec::new(),
        };
        progress.stage(&format!("{label}: loop B"), self.iterations as u64);
        let mut tick = |_: usize| progress.inc();
        let options = RunOptions {
            telemetry: true,
            frame_stride: Some(1),
            ..RunOptions::default()
        };
        let out =
            crate::run::run_loop(&cfg, None, &options, &label, &mut [&mut sampler, &mut tick])?;
        progress.finish();
        let sys = &out.system;
        let n = sys.n_modes;
        let telemetry = out.recordings.telemetry.context("no telemetry")?;
        let frames = out.recordings.frames.context("no frames")?;
        let side = frames.side;
        let nf = frames.steps.len();
        // the truth of every recorded frame, [frames][modes]
        let mut truth = Vec::with_capacity(nf * n);
        for &s in &frames.steps {
            truth.extend_from_slice(&telemetry.residual[s * n..(s + 1) * n]);
        }
        let residual_var: Vec<f64> = (0..n)
            .map(|k| variance(&(0..nf).map(|t| truth[t * n + k]).collect::<Vec<_>>()))
            .collect();
        let photons = sys.photons_per_frame();
        // 2. the bounds at the sampled states
        let t0 = Instant::now();
        progress.stage(&format!("{label}: bounds"), sampler.residuals.len() as u64);
        let (mut crb, mut bayes) = (vec![0.0; n], vec![0.0; n]);
        let prior: Vec<f64> = residual_var.iter().map(|v| v.max(1e-30)).collect();
        let mut mean_op: Option<tetrad_sim::bounds::OperatingPoint> = None;
        for r in &sampler.residuals {
            let op = sys.operating_point(r, photons, n)?;
            match &mut mean_op {
                None => mean_op = Some(op.clone()),
                Some(m) => {
                    for (a, b) in m.expected.iter_mut().zip(&op.expected) {
                        *a += b;
                    }
                    for (a, b) in m.jacobian.iter_mut().zip(&op.jacobian) {
                        *a += b;
                    }
                    for (a, b) in m.variance.iter_mut().zip(&op.variance) {
                        *a += b;
                    }
                }
            }
            let fisher = op.fisher(Flux::Nuisance);
            for (acc, v) in crb.iter_mut().zip(fisher.crb()?) {
                *acc += v;
            }
            for (acc, v) in bayes.iter_mut().zip(fisher.bayesian(&prior)?) {
                *acc += v;
            }
            progress.inc();
        }
        let ns = sampler.residuals.len() as f64;
        crb.iter_mut()
            .chain(bayes.iter_mut())
            .for_each(|v| *v /= ns);
        // the mean operating point of the states (expected frame, Jacobian, variance)
        let mut mean_op = mean_op.context("no state sampled")?;
        mean_op
            .expected
            .iter_mut()
            .chain(mean_op.jacobian.iter_mut())
            .chain(mean_op.variance.iter_mut())
            .for_each(|v| *v /= ns);
        let bounds_s = t0.elapsed().as_secs_f64();
        progress.finish();
        // 3. the estimators on the recorded frames, in order (the filters with the loop's
        // detector keys)
        let filter = |alpha: f64, shrinkage: Shrinkage| {
            loop_filter(
                &cfg,
                DenoiseConfig {
                    alpha,
                    shrinkage,
                    ..DenoiseConfig::default()
                },
            )
        };
        let flat = vec![0.0; cfg.telescope.resolution * cfg.telescope.resolution];
        let wls = PixelWls::new(&sys.operating_point(&flat, photons, n)?)?;
        let mut filters: Vec<(String, DenoiseConfig)> = Vec::new();
        for (alpha, shrinkage) in [
            (1.75, Shrinkage::Hard),
            (1.0, Shrinkage::Hard),
            (1.75, Shrinkage::Soft),
            (1.0, Shrinkage::Soft),
            (1.75, Shrinkage::Garrote),
        ] {
            let name = match shrinkage {
                Shrinkage::Hard => format!("paper α {alpha}"),
                other => format!("{other} α {alpha}"),
            };
            filters.push((name, filter(alpha, shrinkage)));
        }
        filters.push((
            "fast loop mode α 1.75".into(),
            fast_loop(filter(1.75, Shrinkage::Hard)),
        ));
        for alpha in [1.0, 1.75] {
            filters.push((
                format!("wiener α {alpha}"),
                DenoiseConfig {
                    wiener: true,
                    ..filter(alpha, Shrinkage::Hard)
                },
            ));
        }
        for f in &self.extra_filters {
            filters.push((f.name.clone(), loop_filter(&cfg, f.config.clone())));
        }
        let mut estimators: Vec<(String, Option<DenoiseConfig>, Measure)> = vec![
            ("noisy (slope LS)".into(), None, Measure::Slopes),
            ("pixel WLS".into(), None, Measure::Wls(Box::new(wls))),
            (
                "pixel WLS, mean state".into(),
                None,
                Measure::Wls(Box::new(PixelWls::new(&mean_op)?)),
            ),
        ];
        for (name, d) in filters {
            let mut p = crate::run::loop_processor(sys, Some(&d))
                .with_context(|| format!("{label}: {name}"))?;
            p.begin(&RunStart {
                magnitude: g,
                n_modes: n,
            })
            .map_err(|e| anyhow::anyhow!("{label}: {name}: {e}"))?;
            estimators.push((name, Some(d), Measure::Processor(p)));
        }
        let mut stats = Vec::new();
        for (name, denoise, measure) in &mut estimators {
            progress.stage(&format!("{label}: {name}"), nf as u64);
            let mut norm = sys.slope_norm(photons);
            let mut m = Vec::with_capacity(nf * n);
            let t0 = Instant::now();
            for t in 0..nf {
                let raw = &frames.noisy[t * side * side..(t + 1) * side * side];
                let view = ArrayView2::from_shape((side, side), raw)?;
                let est = match measure {
                    Measure::Slopes => sys.measure_frame(view, &mut norm)?,
                    Measure::Wls(w) => w.estimate(raw).0,
                    Measure::Processor(p) => {
                        let mut f = view.to_owned();
                        match p.process(f.view_mut()) {
                            Ok(Processed::InPlace) => sys.measure_frame(f.view(), &mut norm)?,
                            Ok(Processed::Modal(_)) => {
                                bail!("{label}: {name}: per-mode estimates are not scored here")
                            }
                            Err(e) => bail!("{label}: {name}, frame {t}: {e}"),
                        }
                    }
                };
                m.extend_from_slice(&est);
                progress.inc();
            }
            let ms = t0.elapsed().as_secs_f64() * 1e3 / nf as f64;
            progress.finish();
            let (gamma, error, snr) = mode_stats(&m, &truth, n);
            stats.push((
                EstimatorStats {
                    name: name.clone(),
                    denoiser: denoise.is_some(),
                    gamma,
                    error,
                    snr,
                    ms_per_frame: ms,
                },
                m,
                denoise.clone(),
            ));
        }
        // 4. SR ceilings under OMGI control
        let delay = cfg.control.delay;
        // the true disturbance of the recorded frames, [frames][modes], and per mode
        let mut pol_recorded = Vec::with_capacity(nf * n);
        for &s in &frames.steps {
            pol_recorded.extend_from_slice(&telemetry.pol[s * n..(s + 1) * n]);
        }
        let pol: Vec<Vec<f64>> = (0..n)
            .map(|k| pol_recorded.iter().skip(k).step_by(n).copied().collect())
            .collect();
        let controlled_ms: f64 = (0..n)
            .map(|k| (0..nf).map(|t| truth[t * n + k].powi(2)).sum::<f64>() / nf as f64)
            .sum();
        let total_ms = (out.result.residual_rms_nm * 1e-9).powi(2);
        let outside = (total_ms - controlled_ms).max(0.0);
        let ceiling = |noise: &str, nu: &[f64]| -> Result<Ceiling> {
            let mut var = outside;
            for k in 0..n {
                let nu_k = if nu[k].is_finite() { nu[k] } else { 1e6 };
                var += omgi_gain(&pol[k], nu_k, 1.0, delay, 256)
                    .with_context(|| format!("{label}: OMGI of mode {k}"))?
                    .residual_var;
            }
            Ok(Ceiling {
                noise: noise.into(),
                residual_nm: var.sqrt() * 1e9,
                sr: marechal(var.sqrt()),
            })
        };
        // every estimator's ceiling, then the bounds'; the best denoiser is the one of the
        // highest ceiling
        let mut ceilings = stats
            .iter()
            .map(|(e, _, _)| ceiling(&e.name, &e.error))
            .collect::<Result<Vec<_>>>()?;
        let best_index = stats
            .iter()
            .zip(&ceilings)
            .enumerate()
            .filter(|(_, ((e, _, _), _))| e.denoiser)
            .max_by(|a, b| (a.1).1.sr.total_cmp(&(b.1).1.sr))
            .map(|(i, _)| i)
            .context("no denoiser")?;
        let best = stats[best_index].clone();
        ceilings.push(ceiling("CRB", &crb)?);
        ceilings.push(ceiling("Bayesian", &bayes)?);
        // 5. the check loops: the best denoiser and the pixel WLS, each under OMGI gains fitted
        // to its measurement on B's states
        let check_loop = |what: &str,
                          m: &[f64],
                          denoise: Option<DenoiseConfig>,
                          measurement: Measurement|
         -> Result<f64> {
            let fit = tetrad_sim::control::ModalTelemetry {
                n_modes: n,
                pol: pol_recorded.clone(),
                residual: truth.clone(),
                measurement: m.to_vec(),
            };
            let gains: Vec<f64> = tetrad_sim::control::OmgiParams {
                delay,
                segment: 256,
            }
            .check()
            .and_then(|o| o.fit(&fit))
            .with_context(|| format!("{label}: OMGI of {what}"))?
            .iter()
            .map(|m| m.gain)
            .collect();
            let mut c = cfg.clone();
            c.control.controller = ControllerConfig::Gains { gains };
            c.control.measurement = measurement;
            let stage = format!("{label}: loop of {what}");
            progress.stage(&stage, self.iterations as u64);
            let mut tick = |_: usize| progress.inc();
            let r = crate::run::run_loop(
                &c,
                denoise.as_ref(),
                &RunOptions::default(),
                &stage,
                &mut [&mut tick],
            )?;
            progress.finish();
            Ok(r.result.sr_marechal_2200nm)
        };
        let (best_denoiser_loop_sr, pixel_wls_loop_sr) = if self.check_loops {
            let d = best.2.clone().context("the best denoiser has no config")?;
            let wls_m = &stats
                .iter()
                .find(|(e, _, _)| e.name == "pixel WLS")
                .context("no pixel WLS")?
                .1;
            (
                Some(check_loop(
                    &best.0.name,
                    &best.1,
                    Some(d),
                    Measurement::Slopes,
                )?),
                Some(check_loop("pixel WLS", wls_m, None, Measurement::PixelWls)?),
            )
        } else {
            (None, None)
        };
        Ok(MagnitudeHeadroom {
            magnitude: g,
            photons,
            modes: n,
            normalisation: format!("{:?}", cfg.control.normalisation).to_lowercase(),
            frames: nf,
            states: sampler.residuals.len(),
            residual_var,
            crb,
            bayesian: bayes,
            best_denoiser: best.0.name.clone(),
            estimators: stats.into_iter().map(|(s, _, _)| s).collect(),
            ceilings,
            loop_sr: out.result.sr_marechal_2200nm,
            best_denoiser_loop_sr,
            pixel_wls_loop_sr,
            bounds_s,
        })
    }
}

/// The mode groups of the table.
const GROUPS: [(usize, usize); 3] = [(0, 10), (10, 50), (50, usize::MAX)];

fn group_label(g: (usize, usize)) -> String {
    match g {
        (a, usize::MAX) => format!("{}+", a + 1),
        (a, b) => format!("{}–{}", a + 1, b),
    }
}

/// Mean of `v` over the modes of a group (None when the group is empty).
fn group_mean(v: &[f64], g: (usize, usize)) -> Option<f64> {
    let hi = g.1.min(v.len());
    (g.0 < hi).then(|| v[g.0..hi].iter().sum::<f64>() / (hi - g.0) as f64)
}

/// m² as nm².
fn nm2(v: f64) -> f64 {
    v * 1e18
}

impl HeadroomReport {
    /// The headroom table, the ceilings and the modal SNR summary, as Markdown.
    pub fn markdown(&self) -> String {
        let s = &self.study;
        let mut md = format!(
            "# Headroom: the estimation limit of each mode at the loop's operating points\n\n\
             Loop B (noisy frames, tuned per-mode OMGI gains, its modes and normalisation) of \
             `vlt-paper`, seed {} (training), {} steps ({} discarded); bounds at {} states per \
             magnitude (flux a nuisance; the Bayesian prior: the closed-loop residual's variance \
             per mode); estimators on every recorded frame of the same run. Errors are the \
             variances of the unbiased-equivalent estimate, `Var(m − γe)/γ²`, in nm² per mode \
             (mean over the modes of the group); efficiency = CRB / error of the loop's slope \
             least squares.\n",
            s.seed, s.iterations, s.discard, s.states
        );
        md.push_str(
            "\n## Headroom table\n\n| mag | modes | group | residual var. | noisy (slope LS) | \
             efficiency | pixel WLS flat / mean state | best denoiser | CRB | Bayesian |\n\
             |---|---|---|---|---|---|---|---|---|---|\n",
        );
        for m in &self.magnitudes {
            let est = |name: &str| m.estimators.iter().find(|e| e.name == name);
            let noisy = est("noisy (slope LS)");
            let wls = est("pixel WLS");
            let wls_mean = est("pixel WLS, mean state");
            let best = est(&m.best_denoiser);
            for g in GROUPS {
                let Some(rv) = group_mean(&m.residual_var, g) else {
                    continue;
                };
                let cell = |e: Option<&EstimatorStats>| {
                    e.and_then(|e| group_mean(&e.error, g))
                        .map_or("–".into(), |v| format!("{:.3}", nm2(v)))
                };
                let crb = group_mean(&m.crb, g).unwrap_or(f64::NAN);
                let eff = noisy
                    .and_then(|e| group_mean(&e.error, g))
                    .map_or("–".into(), |v| format!("{:.2}", crb / v));
                md.push_str(&format!(
                    "| {} | {} | {} | {:.3} | {} | {} | {} / {} | {} ({}) | {:.3} | {:.3} |\n",
                    m.magnitude,
                    m.modes,
                    group_label(g),
                    nm2(rv),
                    cell(noisy),
                    eff,
                    cell(wls),
                    cell(wls_mean),
                    cell(best),
                    m.best_denoiser,
                    nm2(crb),
                    nm2(group_mean(&m.bayesian, g).unwrap_or(f64::NAN)),
                ));
            }
        }
        md.push_str(
            "\n## SR ceilings under OMGI control (Maréchal, 2.2 µm)\n\nEach mode's OMGI-optimal \
             residual for its true disturbance on this run and white measurement noise at the \
             given level, summed with B's residual outside its controlled modes. Checked against \
             loops: B's own SR on this run, and the best denoiser's (the highest ceiling of the \
             filters) loop under OMGI gains fitted to its measurement on B's states. The \
             Bayesian column reads the bound as white noise of an unbiased measurement, which \
             an estimator reaching it (a shrinkage towards the prior) is not: an optimistic \
             reading.\n\n| mag | noisy | B (loop) | best denoiser | its loop | pixel WLS \
             (flat) | its loop | pixel WLS (mean state) | CRB | Bayesian |\n\
             |---|---|---|---|---|---|---|---|---|---|\n",
        );
        for m in &self.magnitudes {
            let c = |name: &str| {
                m.ceilings
                    .iter()
                    .find(|c| c.noise == name)
                    .map_or("–".into(), |c| format!("{:.1}", 100.0 * c.sr))
            };
            md.push_str(&format!(
                "| {} | {} | {:.1} | {} ({}) | {} | {} | {} | {} | {} | {} |\n",
                m.magnitude,
                c("noisy (slope LS)"),
                100.0 * m.loop_sr,
                c(&m.best_denoiser),
                m.best_denoiser,
                m.best_denoiser_loop_sr
                    .map_or("–".into(), |v| format!("{:.1}", 100.0 * v)),
                c("pixel WLS"),
                m.pixel_wls_loop_sr
                    .map_or("–".into(), |v| format!("{:.1}", 100.0 * v)),
                c("pixel WLS, mean state"),
                c("CRB"),
                c("Bayesian")
            ));
        }
        md.push_str(
            "\n## Modal SNR and sensitivity\n\nMedian over the group's modes of the modal SNR \
             `γ² Var(e) / Var(m − γe)` and of γ (a filter that lowers the error by lowering γ \
             lowers the SNR), and ms per frame of each estimator in this study. On the modes \
             that carry 90 % of the residual (the largest residual variances first): on how \
             many the SNR is at least the noisy measurement's, and the median ratio of the two \
             there.\n\n| mag | estimator | SNR 1–10 | SNR 11–50 | SNR 51+ | γ 1–10 | γ 11–50 \
             | SNR ≥ noisy (90 % modes) | SNR / noisy | ms/frame |\n\
             |---|---|---|---|---|---|---|---|---|---|\n",
        );
        for m in &self.magnitudes {
            let top = modes_carrying(&m.residual_var, 0.9);
            let noisy = m
                .estimators
                .first()
                .map(|e| e.snr.clone())
                .unwrap_or_default();
            for e in &m.estimators {
                let (above, ratio) = snr_against(&e.snr, &noisy, &top);
                let med = |v: &[f64], g: (usize, usize)| {
                    let hi = g.1.min(v.len());
                    if g.0 >= hi {
                        return "–".to_string();
                    }
                    let mut x = v[g.0..hi].to_vec();
                    x.sort_by(f64::total_cmp);
                    format!("{:.2}", x[x.len() / 2])
                };
                md.push_str(&format!(
                    "| {} | {} | {} | {} | {} | {} | {} | {above}/{} | {ratio:.2} | {:.3} |\n",
                    m.magnitude,
                    e.name,
                    med(&e.snr, GROUPS[0]),
                    med(&e.snr, GROUPS[1]),
                    med(&e.snr, GROUPS[2]),
                    med(&e.gamma, GROUPS[0]),
                    med(&e.gamma, GROUPS[1]),
                    top.len(),
                    e.ms_per_frame
                ));
            }
        }
        md
    }

    /// Write `headroom.md`, `headroom.json` and `headroom_MAG.png` (per-mode variances: the
    /// residual, the estimators' errors and the bounds, the paper's Fig. 6 with the bounds)
    /// into `out`, atomically.
    pub fn write(&self, out: &Path) -> Result<()> {
        write_bytes_atomic(&out.join("headroom.md"), self.markdown().as_bytes())?;
        write_bytes_atomic(
            &out.join("headroom.json"),
            serde_json::to_string_pretty(&crate::provenance::stamp(serde_json::to_value(self)?))?
                .as_bytes(),
        )?;
        for m in &self.magnitudes {
            let pts = |v: &[f64]| -> Vec<crate::plot::RangePoint> {
                v.iter()
                    .enumerate()
                    .map(|(k, &x)| {
                        let y = nm2(x);
                        ((k + 1) as f64, y, y, y)
                    })
                    .collect()
            };
            let mut series = vec![("closed-loop residual".to_string(), pts(&m.residual_var))];
            for e in &m.estimators {
                series.push((format!("error: {}", e.name), pts(&e.error)));
            }
            series.push(("CRB".into(), pts(&m.crb)));
            series.push(("Bayesian bound".into(), pts(&m.bayesian)));
            let name = format!(
                "headroom_{}.png",
                format!("{}", m.magnitude).replace('.', "_")
            );
            let tmp = out.join(format!(".{name}.tmp.png"));
            crate::plot::lines_with_range(
                &tmp,
                &format!(
                    "Per-mode variances at magnitude {} (loop B's states)",
                    m.magnitude
                ),
                "KL mode",
                "variance (nm²)",
                &series,
                crate::plot::Axes {
                    log_y: true,
                    y_from_zero: false,
                    markers: false,
                },
            )
            .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
            std::fs::rename(&tmp, out.join(&name))
                .with_context(|| format!("writing {}", out.join(&name).display()))?;
        }
        Ok(())
    }
}

/// The modes that carry the share `share` of the total of `var` (the largest first), in
/// that order.
pub fn modes_carrying(var: &[f64], share: f64) -> Vec<usize> {
    let mut order: Vec<usize> = (0..var.len()).collect();
    order.sort_by(|&a, &b| var[b].total_cmp(&var[a]).then(a.cmp(&b)));
    let total: f64 = var.iter().sum();
    let mut acc = 0.0;
    let mut out = Vec::new();
    for k in order {
        if acc >= share * total {
            break;
        }
        acc += var[k];
        out.push(k);
    }
    out
}

/// On the modes `modes`: how many have `snr ≥ noisy`, and the median of `snr / noisy`.
pub fn snr_against(snr: &[f64], noisy: &[f64], modes: &[usize]) -> (usize, f64) {
    let mut ratios: Vec<f64> = modes
        .iter()
        .filter(|&&k| k < snr.len() && k < noisy.len())
        .map(|&k| snr[k] / noisy[k])
        .collect();
    let above = ratios.iter().filter(|r| **r >= 1.0).count();
    ratios.sort_by(f64::total_cmp);
    let median = ratios.get(ratios.len() / 2).copied().unwrap_or(f64::NAN);
    (above, median)
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_modes_of_ninety_percent_and_the_snr_count() {
        let var = [1.0, 6.0, 0.5, 2.0, 0.5];
        // 6 + 2 + 1 = 9 of 10
        assert_eq!(super::modes_carrying(&var, 0.9), vec![1, 3, 0]);
        assert_eq!(super::modes_carrying(&var, 0.5), vec![1]);
        let (above, median) = super::snr_against(&[2.0, 1.0, 9.0, 0.5, 0.0], &[1.0; 5], &[1, 3, 0]);
        assert_eq!((above, median), (2, 1.0));
    }

    use super::*;

    #[test]
    fn mode_stats_recover_gain_and_noise() {
        // m = 0.5 e + n with e and n of known variances, 2 modes
        let n = 2;
        let frames = 4000;
        let mut e = Vec::new();
        let mut m = Vec::new();
        for t in 0..frames {
            let x = ((t * 7919) % 1000) as f64 / 1000.0 - 0.5; // variance 1/12
            let y = (((t * 104_729) % 997) as f64 / 997.0 - 0.5) * 0.1; // independent-ish noise
            e.extend([x, -x]);
            m.extend([0.5 * x + y, -0.25 * x]);
        }
        let (g, err, snr) = mode_stats(&m, &e, n);
        assert!((g[0] - 0.5).abs() < 0.01, "{g:?}");
        assert!((g[1] - 0.25).abs() < 1e-9, "{g:?}");
        // noise variance 0.01/12 → referred 0.04/12; SNR 0.25·(1/12)/(0.01/12) = 25
        assert!((err[0] / (0.04 / 12.0) - 1.0).abs() < 0.1, "{err:?}");
        assert!((snr[0] / 25.0 - 1.0).abs() < 0.1, "{snr:?}");
        assert!(err[1] < 1e-20 && snr[1] > 1e10);
    }

    #[test]
    fn bad_parameters_are_errors_naming_the_option() {
        let e = |h: Headroom| h.check().unwrap_err().to_string();
        assert!(
            e(Headroom {
                seed: 3,
                ..Headroom::default()
            })
            .contains("--seed 3")
        );
        assert!(
            e(Headroom {
                mags: vec![],
                ..Headroom::default()
            })
            .contains("--mags")
        );
        assert!(
            e(Headroom {
                states: 0,
                ..Headroom::default()
            })
            .contains("--states")
        );
        assert!(
            e(Headroom {
                iterations: 220,
                ..Headroom::default()
            })
            .contains("--iterations")
        );
    }

    #[test]
    fn group_means_and_labels() {
        let v: Vec<f64> = (0..60).map(|k| k as f64).collect();
        assert_eq!(group_mean(&v, GROUPS[0]), Some(4.5));
        assert_eq!(group_mean(&v, GROUPS[2]), Some(54.5));
        assert_eq!(group_mean(&v[..20], GROUPS[2]), None);
        assert_eq!(group_label(GROUPS[1]), "11–50");
        assert_eq!(group_label(GROUPS[2]), "51+");
    }
}
