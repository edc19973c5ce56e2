//! Closed-loop runs: the denoiser as the loop's frame processor, preset handling and result files.

use std::path::{Path, PathBuf};

use ndarray::{Array2, ArrayView2, ArrayViewMut2};
use serde::Serialize;
use tetrad_denoise::{DenoiseConfig, Denoiser, PilotKind};
use tetrad_noise::DetectorNoise;
use tetrad_sim::scao::{
    FrameProcessor, ModalBasisConfig, ModalFrames, RunResult, ScaoConfig, SimError, preset,
};

/// The paper's denoiser as a frame processor: σ̂ (or the σ map) per frame from its noise model,
/// the α of its α scheme, and for a per-mode scheme one estimate per distinct α_k with the
/// mode → estimate map ([`FrameProcessor::process_modal`]; α_k = 0: the noisy frame).
///
/// Pilot of the `map` and `fit` models in the loop: `previous` is the previous step's denoised
/// frame and `mean` the running mean of the raw frames (including the current one); the first
/// frame of a run falls back to the smoothed frame.
pub struct DenoiseProcessor {
    denoiser: Denoiser,
    magnitude: Option<f64>,
    previous: Option<Array2<f32>>,
    mean: Option<(usize, Array2<f64>)>,
}

impl DenoiseProcessor {
    /// Wrap a denoiser.
    pub fn new(config: DenoiseConfig) -> Result<Self, tetrad_denoise::DenoiseError> {
        Ok(Self::from_denoiser(Denoiser::new(config)?))
    }

    /// Wrap a built denoiser (e.g. one with a bad-pixel map).
    pub fn from_denoiser(denoiser: Denoiser) -> Self {
        DenoiseProcessor {
            denoiser,
            magnitude: None,
            previous: None,
            mean: None,
        }
    }

    /// The pilot of this frame (and update the running mean).
    fn pilot(&mut self, frame: ArrayView2<'_, f32>) -> Option<Array2<f32>> {
        match self.denoiser.config().pilot {
            PilotKind::Smooth => None,
            PilotKind::Previous => self.previous.clone(),
            PilotKind::Mean => {
                let (n, sum) = self
                    .mean
                    .get_or_insert_with(|| (0, Array2::zeros(frame.dim())));
                *n += 1;
                sum.zip_mut_with(&frame, |s, &f| *s += f64::from(f));
                let n = *n as f64;
                Some(sum.mapv(|s| (s / n) as f32))
            }
        }
    }
}

impl FrameProcessor for DenoiseProcessor {
    fn name(&self) -> String {
        let c = self.denoiser.config();
        match c.alpha_scheme {
            tetrad_denoise::AlphaSchemeConfig::Global => format!("paper(alpha={})", c.alpha),
            _ => format!("paper({})", self.denoiser.alpha_scheme().name()),
        }
    }

    fn process(&mut self, frame: ArrayViewMut2<'_, f32>) -> Result<(), String> {
        if self.denoiser.alpha_scheme().mode_alphas().is_some() {
            return Err("a per-mode α scheme needs the loop's modal measurement \
                        (FrameProcessor::process_modal)"
                .into());
        }
        self.process_modal(frame, 0).map(|_| ())
    }

    fn process_modal(
        &mut self,
        mut frame: ArrayViewMut2<'_, f32>,
        n_modes: usize,
    ) -> Result<Option<ModalFrames>, String> {
        let pilot = self.pilot(frame.view());
        let est = self
            .denoiser
            .denoise_scheme(
                frame.view(),
                pilot.as_ref().map(|p| p.view()),
                self.magnitude,
            )
            .map_err(|e| e.to_string())?;
        let Some(alphas_k) = self.denoiser.alpha_scheme().mode_alphas() else {
            let out = est
                .frames
                .into_iter()
                .next()
                .unwrap_or_else(|| frame.to_owned());
            frame.assign(&out);
            self.previous = Some(out);
            return Ok(None);
        };
        if alphas_k.len() != n_modes {
            return Err(format!(
                "alpha_scheme.alphas has {} values but the loop controls {n_modes} modes",
                alphas_k.len()
            ));
        }
        let mode_source = alphas_k
            .iter()
            .map(|a| est.alphas.iter().position(|b| b == a))
            .collect();
        // the pilot `previous` of a per-mode scheme: the estimate at the largest α
        self.previous = est.frames.last().cloned();
        Ok(Some(ModalFrames {
            frames: est.frames,
            mode_source,
        }))
    }

    fn set_magnitude(&mut self, magnitude: f64) {
        self.magnitude = Some(magnitude);
        self.previous = None;
        self.mean = None;
    }
}

/// The denoiser's loop mode as the frame processor (`loop_refresh` in the filter config): the
/// run's frames as a time series, block matches and σ̂ refreshed every R frames
/// ([`tetrad_denoise::LoopDenoiser`]); a new run (magnitude) starts a new series.
pub struct LoopModeProcessor {
    lm: tetrad_denoise::LoopDenoiser,
}

impl LoopModeProcessor {
    /// Wrap a loop-mode denoiser.
    pub fn new(lm: tetrad_denoise::LoopDenoiser) -> Self {
        LoopModeProcessor { lm }
    }
}

impl FrameProcessor for LoopModeProcessor {
    fn name(&self) -> String {
        let c = self.lm.denoiser().config();
        format!(
            "paper(alpha={}, loop refresh {})",
            c.alpha,
            self.lm.config().refresh
        )
    }

    fn process(&mut self, mut frame: ArrayViewMut2<'_, f32>) -> Result<(), String> {
        if self.lm.denoiser().alpha_scheme().mode_alphas().is_some() {
            return Err("the loop mode does not take a per-mode α scheme".into());
        }
        let out = self.lm.denoise(frame.view()).map_err(|e| e.to_string())?;
        frame.assign(&out.frame);
        Ok(())
    }

    fn set_magnitude(&mut self, _magnitude: f64) {
        self.lm.reset();
    }
}

/// The filter's detector keys of the `map` and `gat` models for a loop detector: gain 1, read
/// noise the loop's (its rounding to whole electrons included), EMCCD: excess factor 2 and the
/// read noise divided by the EM gain, the loop's dark and background. The loop's ADC step is
/// the quantisation step.
pub fn filter_detector(loop_detector: &tetrad_sim::scao::DetectorConfig) -> DetectorNoise {
    let d = loop_detector;
    let ron_var = if d.round_read_noise {
        tetrad_noise::map::rounded_normal_variance(d.ron)
    } else {
        d.ron * d.ron
    };
    let em = d.em_gain > 1.0;
    DetectorNoise {
        gain: 1.0,
        excess_factor: if em { 2.0 } else { 1.0 },
        ron: if em {
            ron_var.sqrt() / d.em_gain
        } else {
            ron_var.sqrt()
        },
        dark: d.dark_current,
        background: d.background,
        quantization_step: if em {
            d.adc_step / d.em_gain
        } else {
            d.adc_step
        },
    }
}

/// Merge `over` into `base` (tables recursively, other values replaced).
fn merge(base: &mut toml::Value, over: toml::Value) {
    match (base, over) {
        (toml::Value::Table(b), toml::Value::Table(o)) => {
            for (k, v) in o {
                match b.get_mut(&k) {
                    Some(bv) => merge(bv, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (b, o) => *b = o,
    }
}

/// Errors building a loop configuration.
#[derive(Debug, thiserror::Error)]
pub enum LoopConfigError {
    /// Unknown preset.
    #[error("unknown preset '{0}' (available: vlt-paper)")]
    Preset(String),
    /// TOML problem.
    #[error("{0}")]
    Toml(String),
    /// Simulator error.
    #[error(transparent)]
    Sim(#[from] SimError),
}

/// A preset, optionally overridden by a (partial) TOML file; relative file paths in the modal
/// basis are resolved against the repository when they do not exist from the working directory.
pub fn load_config(
    preset_name: &str,
    overrides: Option<&str>,
) -> Result<ScaoConfig, LoopConfigError> {
    let text = preset(preset_name).ok_or_else(|| LoopConfigError::Preset(preset_name.into()))?;
    let mut value: toml::Value =
        toml::from_str(text).map_err(|e| LoopConfigError::Toml(e.to_string()))?;
    if let Some(o) = overrides {
        let ov: toml::Value =
            toml::from_str(o).map_err(|e| LoopConfigError::Toml(e.to_string()))?;
        merge(&mut value, ov);
    }
    let mut cfg: ScaoConfig = value
        .try_into()
        .map_err(|e: toml::de::Error| LoopConfigError::Toml(e.to_string()))?;
    if let ModalBasisConfig::File { path } = &cfg.control.modal_basis
        && path.is_relative()
        && !path.exists()
    {
        let alt = repo_root().join(path);
        cfg.control.modal_basis = ModalBasisConfig::File { path: alt };
    }
    Ok(cfg)
}

/// The repository root (where `data/` lives).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The result file of one run.
#[derive(Serialize)]
pub struct RunFile<'a> {
    /// Maréchal SR at 2.2 µm.
    pub sr_marechal_2200nm: f64,
    /// Long-exposure on-axis K-band SR.
    pub sr_long_exposure_k: f64,
    /// Residual RMS (nm).
    pub residual_rms_nm: f64,
    /// Median ms per loop step.
    pub ms_per_iteration_median: f64,
    /// Calibration time (s): modal basis, valid pixels, interaction matrix, reconstructor.
    pub calibration_s: f64,
    /// Of which the push-pull interaction matrix (s).
    pub interaction_matrix_s: f64,
    /// Photons per frame.
    pub photons_per_frame_mean: f64,
    /// Controlled modes.
    pub modes: usize,
    /// Frame processor.
    pub processor: &'a str,
    /// Controller.
    pub controller: &'a str,
    /// The controller's per-mode gains at the end of the run.
    pub final_gains: &'a [f64],
    /// The loop diverged and was stopped (SR then 0).
    pub diverged: bool,
    /// The step at which it diverged.
    pub diverged_step: Option<usize>,
    /// Denoiser configuration when one ran.
    pub denoise: Option<&'a DenoiseConfig>,
    /// The whole loop configuration, seeds included.
    pub config: &'a ScaoConfig,
    /// Residual RMS per step (nm).
    pub residual_rms_nm_per_step: &'a [f64],
}

impl<'a> RunFile<'a> {
    /// Assemble from a run.
    pub fn new(
        r: &'a RunResult,
        (calibration_s, interaction_matrix_s): (f64, f64),
        config: &'a ScaoConfig,
        denoise: Option<&'a DenoiseConfig>,
    ) -> Self {
        RunFile {
            sr_marechal_2200nm: r.sr_marechal_2200nm,
            sr_long_exposure_k: r.sr_long_exposure_k,
            residual_rms_nm: r.residual_rms_nm,
            ms_per_iteration_median: r.ms_per_iteration_median,
            calibration_s,
            interaction_matrix_s,
            photons_per_frame_mean: r.photons_per_frame_mean,
            modes: r.modes,
            processor: &r.processor,
            controller: &r.controller,
            final_gains: &r.final_gains,
            diverged: r.diverged,
            diverged_step: r.diverged_step,
            denoise,
            config,
            residual_rms_nm_per_step: &r.residual_rms_nm_per_step,
        }
    }
}
