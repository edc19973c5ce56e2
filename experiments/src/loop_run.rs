//! Closed-loop runs: the denoiser as the loop's frame processor, preset handling and result files.

use std::path::{Path, PathBuf};

use ndarray::ArrayViewMut2;
use serde::Serialize;
use tetrad_denoise::{DenoiseConfig, Denoiser};
use tetrad_sim::scao::{FrameProcessor, ModalBasisConfig, RunResult, ScaoConfig, SimError, preset};

/// The paper's denoiser as a frame processor (σ̂ per frame from its noise model).
pub struct DenoiseProcessor {
    denoiser: Denoiser,
}

impl DenoiseProcessor {
    /// Wrap a denoiser.
    pub fn new(config: DenoiseConfig) -> Result<Self, tetrad_denoise::DenoiseError> {
        Ok(DenoiseProcessor {
            denoiser: Denoiser::new(config)?,
        })
    }
}

impl FrameProcessor for DenoiseProcessor {
    fn name(&self) -> String {
        format!("paper(alpha={})", self.denoiser.config().alpha)
    }

    fn process(&mut self, mut frame: ArrayViewMut2<'_, f32>) -> Result<(), String> {
        let out = self
            .denoiser
            .denoise(frame.view())
            .map_err(|e| e.to_string())?;
        frame.assign(&out.frame);
        Ok(())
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
            denoise,
            config,
            residual_rms_nm_per_step: &r.residual_rms_nm_per_step,
        }
    }
}
