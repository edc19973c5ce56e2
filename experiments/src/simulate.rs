//! One closed-loop run as `tetrad simulate` makes it, from its options: the preset and its
//! overrides, the frame processor (the noisy frames or the denoiser, with the filter options,
//! the loop mode and a tuned profile), the controller (trained first where it must be), the
//! normalisation and the measurement. The CLI's `simulate` and the Python module's
//! `tetrad.simulate` both build their run here, so the two give the same bits.
//!
//! The steps, in the CLI's order: [`SimulateSpec::loop_config`] (the preset, the overrides
//! file and the loop options), [`SimulateSpec::setup`] (processor, tuned profile, measurement,
//! normalisation, controller choice), [`train`] (OMGI gains or a fitted predictive
//! controller, when chosen), then [`crate::run::run_loop`] and [`result_json`].

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use tetrad_denoise::{BasisSpec, DenoiseConfig, EstimatorKind, PilotKind};
use tetrad_sim::{Normalisation, RunResult, ScaoConfig};

use crate::control::{
    ControllerChoice, TunedFile, apply_profile, loop_filter, parse_alpha_scheme, parse_controller,
};
use crate::loop_run::{RunFile, load_config};
use crate::predictive::PredictiveKind;

/// The loop-mode keys of the filter config (`loop_refresh`, `loop_sigma_refresh`,
/// `loop_rotate`, `temporal`, `temporal_positions`): any of them turns the loop mode on.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct LoopKeys {
    /// `loop_refresh` (the CLI's `--loop-mode R`).
    pub loop_refresh: Option<usize>,
    /// `loop_sigma_refresh`.
    pub loop_sigma_refresh: Option<usize>,
    /// `loop_rotate` (set when true).
    pub loop_rotate: bool,
    /// `temporal` (L).
    pub temporal: Option<usize>,
    /// `temporal_positions` (P).
    pub temporal_positions: Option<usize>,
}

impl LoopKeys {
    /// Whether any key is given.
    pub fn any(&self) -> bool {
        self.loop_refresh.is_some()
            || self.loop_sigma_refresh.is_some()
            || self.loop_rotate
            || self.temporal.is_some()
            || self.temporal_positions.is_some()
    }

    /// Set the given keys in a filter config, and check it.
    pub fn apply(&self, cfg: &mut DenoiseConfig) -> Result<()> {
        if let Some(r) = self.loop_refresh {
            cfg.loop_refresh = Some(r);
        }
        if let Some(s) = self.loop_sigma_refresh {
            cfg.loop_sigma_refresh = Some(s);
        }
        if self.loop_rotate {
            cfg.loop_rotate = true;
        }
        if let Some(l) = self.temporal {
            cfg.temporal = Some(l);
        }
        if let Some(p) = self.temporal_positions {
            cfg.temporal_positions = Some(p);
        }
        cfg.validate().context("loop-mode options")?;
        Ok(())
    }
}

/// The frame processor.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub enum ProcessorChoice {
    /// The noisy frames (`--denoise none`).
    #[default]
    Noisy,
    /// The denoiser (`--denoise paper`): the filter config from the options, the loop's
    /// detector for the `map` and `gat` models.
    Paper,
    /// A processor of the caller's own (e.g. a Python callable): no denoiser config, no filter
    /// options, no tuned profile and no controller trained with the processor.
    Custom,
}

/// The denoiser's options (with [`ProcessorChoice::Paper`]), in the order they apply.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FilterOptions {
    /// A filter config file (TOML; any keys of the filter config); the options override it.
    pub filter_config: Option<PathBuf>,
    /// α.
    pub alpha: Option<f64>,
    /// The loop mode.
    pub loop_keys: LoopKeys,
    /// Pupil transform: frame or hadamard.
    pub pupils: Option<String>,
    /// Basis (bior1.5, …, pca:FILE.npz, dict:FILE.npz, kl:FILE.npz).
    pub basis: Option<String>,
    /// Noise model: global, map, gat, fit.
    pub noise: Option<String>,
    /// σ̂ estimator of the global model: paper, chen, mad.
    pub estimator: Option<String>,
    /// Fixed σ (e-).
    pub sigma: Option<f64>,
    /// Pilot: smooth, previous, mean.
    pub pilot: Option<String>,
    /// α scheme: global, table:FILE, per-mode:FILE.
    pub alpha_scheme: Option<String>,
}

/// Names of [`FilterOptions`]' fields, for a caller's own error messages.
pub const FILTER_OPTIONS: [&str; 10] = [
    "alpha",
    "loop_keys",
    "pupils",
    "basis",
    "noise",
    "estimator",
    "sigma",
    "pilot",
    "alpha_scheme",
    "filter_config",
];

impl FilterOptions {
    /// The options given, by name ([`FILTER_OPTIONS`] order).
    pub fn given(&self) -> Vec<&'static str> {
        let set = [
            self.alpha.is_some(),
            self.loop_keys.any(),
            self.pupils.is_some(),
            self.basis.is_some(),
            self.noise.is_some(),
            self.estimator.is_some(),
            self.sigma.is_some(),
            self.pilot.is_some(),
            self.alpha_scheme.is_some(),
            self.filter_config.is_some(),
        ];
        FILTER_OPTIONS
            .iter()
            .zip(set)
            .filter_map(|(n, s)| s.then_some(*n))
            .collect()
    }

    /// The denoiser config of the loop `cfg`: the file (or the defaults, with the loop's
    /// detector unless the file has a `[detector]` table), then the options.
    pub fn config(&self, cfg: &ScaoConfig) -> Result<DenoiseConfig> {
        let (mut d, own_detector) = match &self.filter_config {
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .with_context(|| format!("reading {}", p.display()))?;
                let d = DenoiseConfig::from_toml_str(&text)
                    .with_context(|| format!("filter config {}", p.display()))?;
                let has = toml::from_str::<toml::Table>(&text)
                    .map(|t| t.contains_key("detector"))
                    .unwrap_or(false);
                (d, has)
            }
            None => (DenoiseConfig::default(), false),
        };
        if !own_detector {
            d = loop_filter(cfg, d);
        }
        if let Some(x) = self.alpha {
            d.alpha = x;
        }
        self.loop_keys.apply(&mut d)?;
        if let Some(p) = &self.pupils {
            d.pupils = p.parse().map_err(|e| anyhow::anyhow!("--pupils: {e}"))?;
        }
        if let Some(b) = &self.basis {
            d.basis = b.parse::<BasisSpec>()?;
        }
        if let Some(n) = &self.noise {
            d.noise = n.parse().map_err(|e| anyhow::anyhow!("--noise: {e}"))?;
        }
        if let Some(e) = &self.estimator {
            d.estimator = e
                .parse::<EstimatorKind>()
                .map_err(|e| anyhow::anyhow!("--estimator: {e}"))?;
        }
        if let Some(x) = self.sigma {
            d.sigma = Some(x);
        }
        if let Some(p) = &self.pilot {
            d.pilot = parse_pilot(p)?;
        }
        if let Some(x) = &self.alpha_scheme {
            d.alpha_scheme = parse_alpha_scheme(x)?;
        }
        d.validate()?;
        Ok(d)
    }
}

/// A pilot by name: smooth, previous, mean.
pub fn parse_pilot(p: &str) -> Result<PilotKind> {
    Ok(match p {
        "smooth" => PilotKind::Smooth,
        "previous" => PilotKind::Previous,
        "mean" => PilotKind::Mean,
        other => bail!("--pilot: unknown pilot '{other}' (smooth, previous, mean)"),
    })
}

/// A slope normalisation by name: frame, mean, calibrated.
pub fn parse_normalisation(n: &str) -> Result<Normalisation> {
    Ok(match n {
        "frame" => Normalisation::Frame,
        "mean" => Normalisation::Mean,
        "calibrated" => Normalisation::Calibrated,
        other => bail!("--normalisation: unknown '{other}' (frame, mean, calibrated)"),
    })
}

/// Every option of one `tetrad simulate` run but its output files.
#[derive(Clone, Debug, PartialEq)]
pub struct SimulateSpec {
    /// Built-in preset (`vlt-paper`).
    pub preset: String,
    /// Loop configuration overrides (TOML text, any subset of the preset's keys) and the name
    /// its errors give (e.g. `config FILE`).
    pub overrides: Option<(String, String)>,
    /// Guide-star magnitude.
    pub mag: Option<f64>,
    /// Loop rate (Hz).
    pub freq: Option<f64>,
    /// Read-out noise (e-).
    pub ron: Option<f64>,
    /// Controlled KL modes.
    pub modes: Option<usize>,
    /// Modulation radius (λ/D).
    pub modulation: Option<f64>,
    /// Fried parameter at 500 nm (m).
    pub r0: Option<f64>,
    /// Loop steps.
    pub iterations: Option<usize>,
    /// Steps left out of the statistics.
    pub discard: Option<usize>,
    /// Seed: atmosphere seed S, noise seed S + 1.
    pub seed: Option<u64>,
    /// The frame processor.
    pub processor: ProcessorChoice,
    /// The denoiser's options.
    pub filter: FilterOptions,
    /// Controller (`integrator`, `gains:FILE`, `omgi`, `close[:FILE]`, `polc`, `kalman`,
    /// `predictor[-N]`, …).
    pub controller: Option<String>,
    /// Slope normalisation: frame, mean, calibrated.
    pub normalisation: Option<String>,
    /// Modal measurement: slopes or pixel-wls.
    pub measurement: Option<String>,
    /// Tuned profiles file.
    pub tuned: Option<PathBuf>,
}

impl Default for SimulateSpec {
    fn default() -> Self {
        SimulateSpec {
            preset: "vlt-paper".into(),
            overrides: None,
            mag: None,
            freq: None,
            ron: None,
            modes: None,
            modulation: None,
            r0: None,
            iterations: None,
            discard: None,
            seed: None,
            processor: ProcessorChoice::Noisy,
            filter: FilterOptions::default(),
            controller: None,
            normalisation: None,
            measurement: None,
            tuned: None,
        }
    }
}

/// What must be trained before the run.
#[derive(Clone, Debug, PartialEq)]
pub enum Training {
    /// Nothing.
    None,
    /// OMGI's per-mode gains (a training run on seed 1000).
    Omgi,
    /// A predictive controller fitted from two training runs on seed 1000.
    Fit(PredictiveKind),
}

impl SimulateSpec {
    /// The loop configuration: the preset, the overrides and the loop options.
    pub fn loop_config(&self) -> Result<ScaoConfig> {
        let mut cfg = load_config(&self.preset, self.overrides.as_ref().map(|o| o.1.as_str()))
            .with_context(|| match &self.overrides {
                Some((name, _)) => name.clone(),
                None => format!("preset {}", self.preset),
            })?;
        if let Some(m) = self.mag {
            cfg.run.magnitude = m;
        }
        if let Some(f) = self.freq {
            if f.is_nan() || f <= 0.0 {
                bail!("--freq must be > 0");
            }
            cfg.telescope.frequency = f;
        }
        if let Some(r) = self.ron {
            cfg.detector.ron = r;
        }
        if self.modes.is_some() {
            cfg.control.modes = self.modes;
        }
        if let Some(m) = self.modulation {
            cfg.pyramid.modulation = m;
        }
        if let Some(r0) = self.r0 {
            cfg.atmosphere.r0 = r0;
        }
        if let Some(n) = self.iterations {
            // a run shorter than the configured discard, with no discard given, keeps the
            // configured share of discarded steps (vlt-paper: 200 of 1200, a sixth)
            if self.discard.is_none() && cfg.run.discard >= n && cfg.run.iterations > 0 {
                cfg.run.discard = n * cfg.run.discard / cfg.run.iterations;
            }
            cfg.run.iterations = n;
        }
        if let Some(d) = self.discard {
            cfg.run.discard = d;
        }
        if let Some(s) = self.seed {
            cfg.run.atmosphere_seed = s;
            cfg.run.noise_seed = s + 1;
        }
        if cfg.run.discard >= cfg.run.iterations {
            bail!(
                "--discard ({}) must be smaller than --iterations ({})",
                cfg.run.discard,
                cfg.run.iterations
            );
        }
        Ok(cfg)
    }

    /// The frame processor, tuned profile, measurement, normalisation and controller of the
    /// run, set in `cfg`; returns the denoiser config (None: no denoiser) and what must be
    /// trained first. `note` is told what a user should see (the tuned profile chosen).
    /// Filter options without the denoiser are an error naming the first one
    /// ([`FILTER_OPTIONS`]) as the caller's `option_name` spells it (`"processor=paper"`:
    /// how the caller chooses the denoiser).
    pub fn setup(
        &self,
        cfg: &mut ScaoConfig,
        option_name: &dyn Fn(&str) -> String,
        note: &mut dyn FnMut(String),
    ) -> Result<(Option<DenoiseConfig>, Training)> {
        let mut denoise = match self.processor {
            ProcessorChoice::Noisy | ProcessorChoice::Custom => {
                if let Some(k) = self.filter.given().first() {
                    let k = option_name(k);
                    if self.processor == ProcessorChoice::Custom {
                        bail!("{k} sets the denoiser: not with a processor of your own");
                    }
                    bail!(
                        "{k} sets the denoiser: use it with {}",
                        option_name("processor=paper")
                    );
                }
                None
            }
            ProcessorChoice::Paper => Some(self.filter.config(cfg)?),
        };
        if let Some(path) = &self.tuned {
            if self.processor == ProcessorChoice::Custom {
                bail!("a tuned profile sets the denoiser's side: not with a processor of your own");
            }
            // a relative path that is not here is the repository's (sim/presets/… from any folder)
            let tuned = if path.exists() || path.is_absolute() {
                TunedFile::load(path)?
            } else {
                TunedFile::load(&crate::loop_run::repo_root().join(path))?
            };
            let p = tuned
                .profile(denoise.is_some(), cfg.run.magnitude)
                .with_context(|| {
                    format!("tuned file {}: no profile for this side", path.display())
                })?;
            note(format!(
                "tuned profile of magnitude {} ({} modes, {:?} normalisation{})",
                p.magnitude,
                p.modes,
                p.normalisation,
                p.alpha.map(|x| format!(", α {x}")).unwrap_or_default()
            ));
            apply_profile(cfg, denoise.as_mut(), p);
        }
        if let Some(m) = &self.measurement {
            cfg.control.measurement = match m.as_str() {
                "slopes" => tetrad_sim::Measurement::Slopes,
                "pixel-wls" => tetrad_sim::Measurement::PixelWls,
                other => bail!("--measurement: unknown measurement '{other}' (slopes, pixel-wls)"),
            };
        }
        if let Some(n) = &self.normalisation {
            cfg.control.normalisation = parse_normalisation(n)?;
        }
        let mut training = Training::None;
        if let Some(c) = &self.controller {
            match parse_controller(c)? {
                ControllerChoice::Config(cc) => {
                    if let Some(n) = crate::predictive::controller_modes(&cc) {
                        let modes = cfg.control.modes.unwrap_or_else(|| {
                            tetrad_sim::paper_modes(cfg.run.magnitude, cfg.telescope.frequency)
                        });
                        if n != modes {
                            bail!(
                                "--controller {c}: the controller has {n} modes but the loop controls {modes} modes (set --modes {n} or use the --tuned profile it was made for)"
                            );
                        }
                    }
                    cfg.control.controller = cc;
                }
                ControllerChoice::Omgi => training = Training::Omgi,
                ControllerChoice::Fit(k) => training = Training::Fit(k),
            }
            if training != Training::None && self.processor == ProcessorChoice::Custom {
                bail!(
                    "--controller {c} is trained on runs with the loop's own processor: not with a processor of your own"
                );
            }
        }
        Ok((denoise, training))
    }
}

/// Train what [`SimulateSpec::setup`] asked for and set it as the loop's controller (in the
/// caller's thread pool); `note` is told what a user should see.
pub fn train(
    cfg: &mut ScaoConfig,
    denoise: Option<&DenoiseConfig>,
    training: &Training,
    note: &mut dyn FnMut(String),
) -> Result<()> {
    match training {
        Training::None => {}
        Training::Omgi => {
            let gains = crate::control::omgi_gains(cfg, denoise)
                .context("--controller omgi: training run on seed 1000")?;
            // a mode whose measured sensitivity came out ≤ 0, or whose noise dominated, gets
            // gain 0: the loop leaves it open (a short training run does this to low-order
            // modes, silently until now)
            let open = gains.iter().filter(|&&g| g < 1e-6).count();
            if open > 0 {
                note(format!(
                    "warning: OMGI left {open} of {} modes at gain 0 (in its {}-step training run their sensitivity was ≤ 0 or their noise dominated), so the loop does not correct them; a short training run does this: train longer (--iterations ≥ 1000)",
                    gains.len(),
                    cfg.run.iterations
                ));
            }
            cfg.control.controller = tetrad_sim::ControllerConfig::Gains { gains };
        }
        Training::Fit(kind) => {
            note(format!(
                "fitting {} on the training seed 1000 (two runs)",
                kind.name()
            ));
            cfg.control.controller = crate::predictive::fit_for_loop(cfg, denoise, *kind)
                .with_context(|| format!("--controller {}: training", kind.name()))?;
        }
    }
    Ok(())
}

/// The result document of a run (`tetrad simulate --out`): the [`RunFile`], the
/// long-exposure PSF's peak when it was recorded, and the tool's version and commit
/// ([`crate::provenance::stamp`]).
pub fn result_json(
    r: &RunResult,
    calibration_s: (f64, f64),
    cfg: &ScaoConfig,
    denoise: Option<&DenoiseConfig>,
    psf_peak: Option<f64>,
) -> Result<serde_json::Value> {
    let file = RunFile::new(r, calibration_s, cfg, denoise);
    let mut doc = serde_json::to_value(&file)?;
    if let Some(p) = psf_peak {
        doc["sr_long_exposure_k_peak"] = serde_json::json!(p);
    }
    Ok(crate::provenance::stamp(doc))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn filter_options_without_the_denoiser_are_refused_by_the_callers_name() {
        let spec = SimulateSpec {
            filter: FilterOptions {
                basis: Some("haar".into()),
                loop_keys: LoopKeys {
                    temporal: Some(3),
                    ..LoopKeys::default()
                },
                ..FilterOptions::default()
            },
            ..SimulateSpec::default()
        };
        assert_eq!(spec.filter.given(), ["loop_keys", "basis"]);
        let mut cfg = spec.loop_config().unwrap();
        let name = |f: &str| format!("<{f}>");
        let e = spec.setup(&mut cfg, &name, &mut |_| {}).unwrap_err();
        assert_eq!(
            e.to_string(),
            "<loop_keys> sets the denoiser: use it with <processor=paper>"
        );
        let custom = SimulateSpec {
            processor: ProcessorChoice::Custom,
            ..spec.clone()
        };
        let e = custom.setup(&mut cfg, &name, &mut |_| {}).unwrap_err();
        assert!(
            e.to_string().contains("not with a processor of your own"),
            "{e}"
        );
        let paper = SimulateSpec {
            processor: ProcessorChoice::Paper,
            ..spec
        };
        let (d, t) = paper.setup(&mut cfg, &name, &mut |_| {}).unwrap();
        let d = d.unwrap();
        assert_eq!(
            (d.temporal, d.basis.to_string().as_str()),
            (Some(3), "haar")
        );
        assert_eq!(t, Training::None);
    }

    #[test]
    fn loop_keys_are_checked() {
        let mut d = DenoiseConfig::default();
        let keys = LoopKeys {
            loop_refresh: Some(0),
            ..LoopKeys::default()
        };
        assert!(keys.any());
        let e = keys.apply(&mut d).unwrap_err();
        assert!(
            format!("{e:#}").contains("config key 'loop_refresh'"),
            "{e:#}"
        );
        assert!(!LoopKeys::default().any());
    }
}
