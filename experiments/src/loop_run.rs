//! Closed-loop runs: the denoiser as the loop's frame processor, preset handling and result files.

use std::path::{Path, PathBuf};

use ndarray::{Array2, ArrayView2, ArrayViewMut2};
use serde::Serialize;
use tetrad_denoise::{DenoiseConfig, Denoiser, PilotKind};
use tetrad_noise::DetectorNoise;
use tetrad_sim::{
    FrameProcessor, ModalBasisConfig, ModalFrames, Processed, ProcessorError, RunResult, RunStart,
    ScaoConfig, SimError, preset,
};

/// The paper's denoiser as a frame processor: σ̂ (or the σ map) per frame from its noise model,
/// the α of its α scheme, and for a per-mode scheme one estimate per distinct α_k with the
/// mode → estimate map ([`Processed::Modal`]; α_k = 0: the noisy frame).
///
/// Pilot of the `map` and `fit` models in the loop: `previous` is the previous step's denoised
/// frame and `mean` the running mean of the raw frames (including the current one); the first
/// frame of a run falls back to the smoothed frame.
pub struct DenoiseProcessor {
    denoiser: Denoiser,
    magnitude: Option<f64>,
    n_modes: usize,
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
            n_modes: 0,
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

    fn begin(&mut self, run: &RunStart) -> Result<(), ProcessorError> {
        self.magnitude = Some(run.magnitude);
        self.n_modes = run.n_modes;
        self.previous = None;
        self.mean = None;
        Ok(())
    }

    fn process(&mut self, mut frame: ArrayViewMut2<'_, f32>) -> Result<Processed, ProcessorError> {
        let pilot = self.pilot(frame.view());
        let est = self
            .denoiser
            .denoise_scheme(
                frame.view(),
                pilot.as_ref().map(|p| p.view()),
                self.magnitude,
            )
            .map_err(|e| ProcessorError(e.to_string()))?;
        let Some(alphas_k) = self.denoiser.alpha_scheme().mode_alphas() else {
            let out = est
                .frames
                .into_iter()
                .next()
                .unwrap_or_else(|| frame.to_owned());
            frame.assign(&out);
            self.previous = Some(out);
            return Ok(Processed::InPlace);
        };
        if alphas_k.len() != self.n_modes {
            return Err(ProcessorError(format!(
                "alpha_scheme.alphas has {} values but the loop controls {} modes",
                alphas_k.len(),
                self.n_modes
            )));
        }
        let mode_source = alphas_k
            .iter()
            .map(|a| est.alphas.iter().position(|b| b == a))
            .collect();
        // the pilot `previous` of a per-mode scheme: the estimate at the largest α
        self.previous = est.frames.last().cloned();
        Ok(Processed::Modal(ModalFrames {
            frames: est.frames,
            mode_source,
        }))
    }
}

/// The denoiser's loop mode as the frame processor (any loop key in the filter config:
/// `loop_refresh`, `loop_rotate`, `temporal`, …): the run's frames as a time series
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
        format!("paper(alpha={}, loop {})", c.alpha, self.lm.config())
    }

    fn begin(&mut self, _run: &RunStart) -> Result<(), ProcessorError> {
        self.lm.reset();
        Ok(())
    }

    fn process(&mut self, mut frame: ArrayViewMut2<'_, f32>) -> Result<Processed, ProcessorError> {
        if self.lm.denoiser().alpha_scheme().mode_alphas().is_some() {
            return Err(ProcessorError(
                "the loop mode does not take a per-mode α scheme".into(),
            ));
        }
        let out = self
            .lm
            .denoise(frame.view())
            .map_err(|e| ProcessorError(e.to_string()))?;
        frame.assign(&out.frame);
        Ok(Processed::InPlace)
    }
}

/// The filter's detector keys of the `map` and `gat` models for a loop detector: gain 1, read
/// noise the loop's (its rounding to whole electrons included), EMCCD: excess factor 2 and the
/// read noise divided by the EM gain, the loop's dark and background. The loop's ADC step is
/// the quantisation step.
pub fn filter_detector(loop_detector: &tetrad_sim::DetectorConfig) -> DetectorNoise {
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
    // the top-level keys of a loop config are its tables: a filter key there was meant for the
    // filter config
    if let Some(t) = value.as_table() {
        let filter_keys = toml::Value::try_from(tetrad_denoise::DenoiseConfig::default())
            .ok()
            .and_then(|v| v.as_table().map(|t| t.keys().cloned().collect::<Vec<_>>()))
            .unwrap_or_default();
        if let Some(k) = t
            .keys()
            .find(|k| filter_keys.contains(k) && !is_loop_table(k))
        {
            return Err(LoopConfigError::Toml(format!(
                "`{k}` is a key of the filter, not of the loop: put it in a filter config file, \
                 `tetrad simulate --denoise paper --filter-config FILE` (the keys of `tetrad \
                 denoise --config`)"
            )));
        }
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

/// The tables of a loop config (a filter key of the same name, e.g. `detector`, is the loop's).
fn is_loop_table(k: &str) -> bool {
    [
        "telescope",
        "atmosphere",
        "photometry",
        "pyramid",
        "dm",
        "detector",
        "control",
        "science",
        "run",
    ]
    .contains(&k)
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

/// Times the filter of one config over a stack of frames in order, pass by pass, in a pool of
/// its own: the loop mode ([`tetrad_denoise::LoopDenoiser`], each pass a new series) when the
/// config sets a loop key, else [`tetrad_denoise::Denoiser::denoise`] per frame (translations
/// on the pool's threads). Several timers can take turns pass by pass, so that a slow spell of
/// the machine falls on all of them alike.
pub struct FilterTimer {
    pool: rayon::ThreadPool,
    filter: TimedFilter,
    /// ms per frame of the recorded passes.
    pub times: Vec<f64>,
}

/// What a [`FilterTimer`] runs.
enum TimedFilter {
    /// The per-frame filter.
    Frame(Box<Denoiser>),
    /// The loop mode.
    Series(Box<tetrad_denoise::LoopDenoiser>),
}

impl FilterTimer {
    /// A timer of `cfg` in a pool of `threads` threads.
    pub fn new(cfg: &DenoiseConfig, threads: usize) -> anyhow::Result<Self> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads.max(1))
            .build()?;
        let den = Denoiser::new(cfg.clone())?;
        let filter = match cfg.loop_config() {
            Some(_) => {
                TimedFilter::Series(Box::new(tetrad_denoise::LoopDenoiser::from_denoiser(den)?))
            }
            None => TimedFilter::Frame(Box::new(den)),
        };
        Ok(FilterTimer {
            pool,
            filter,
            times: Vec::new(),
        })
    }

    /// Run the loop mode on the timer's pool ([`tetrad_denoise::LoopDenoiser::set_parallel`];
    /// the per-frame filter always does): a no-op for the per-frame filter.
    pub fn with_loop_parallel(mut self, parallel: bool) -> Self {
        if let TimedFilter::Series(lm) = &mut self.filter {
            lm.set_parallel(parallel);
        }
        self
    }

    /// One pass over `frames` (a new series), its times kept when `record`.
    pub fn pass(&mut self, frames: &ndarray::Array3<f32>, record: bool) -> anyhow::Result<()> {
        use ndarray::Axis;
        use std::time::Instant;
        let (_, h, w) = frames.dim();
        let FilterTimer {
            pool,
            filter,
            times,
        } = self;
        pool.install(|| -> anyhow::Result<()> {
            let mut out = ndarray::Array2::<f32>::zeros((h, w));
            if let TimedFilter::Series(lm) = filter {
                lm.reset();
            }
            for f in frames.axis_iter(Axis(0)) {
                let t0 = Instant::now();
                match filter {
                    TimedFilter::Series(lm) => {
                        std::hint::black_box(lm.denoise_into(f, out.view_mut())?);
                    }
                    TimedFilter::Frame(den) => {
                        std::hint::black_box(den.denoise(f)?);
                    }
                }
                if record {
                    times.push(t0.elapsed().as_secs_f64() * 1e3);
                }
            }
            Ok(())
        })
    }

    /// The median of the recorded times (NaN when none).
    pub fn median(&self) -> f64 {
        let mut t = self.times.clone();
        t.sort_by(f64::total_cmp);
        t.get(t.len() / 2).copied().unwrap_or(f64::NAN)
    }
}

/// The times (ms per frame) of `repeats` passes of the filter of `cfg` over `frames` in order,
/// after a warm-up pass, in a pool of `threads` threads ([`FilterTimer`]); the loop mode on
/// that pool when `loop_parallel`, else on the calling thread.
pub fn time_filter(
    cfg: &DenoiseConfig,
    frames: &ndarray::Array3<f32>,
    threads: usize,
    loop_parallel: bool,
    repeats: usize,
) -> anyhow::Result<Vec<f64>> {
    let mut t = FilterTimer::new(cfg, threads)?.with_loop_parallel(loop_parallel);
    t.pass(frames, false)?;
    for _ in 0..repeats {
        t.pass(frames, true)?;
    }
    Ok(t.times)
}

/// The shipped stack of consecutive loop frames (200 frames of the `vlt-paper` loop at
/// magnitude 15, `data/loop-vlt/frames_mag15_loop200.npy`; see its generator
/// `experiments/examples/record_loop_stack.rs`).
pub fn loop_stack_path() -> PathBuf {
    repo_root().join("data/loop-vlt/frames_mag15_loop200.npy")
}

/// Frame metrics of a filter run over recorded loop frames **as a time series**, in order (the
/// loop mode and the spatio-temporal groups need the series; the per-frame filter gives the
/// same as [`crate::reference::score_frames`]): modal error ratio, modal gain of the denoised
/// slopes and that of the noisy slopes, on the loop's controlled modes.
pub fn score_series(
    lf: &crate::learned::LoopFrames,
    cfg: &DenoiseConfig,
) -> anyhow::Result<crate::reference::ModalTally> {
    use ndarray::Axis;
    let proj = crate::reference::ModalProjector::new(lf.im.view(), lf.n_modes)?;
    let (noiseless_slopes, noiseless_flux) = lf.noiseless_slopes_and_flux()?;
    let den = Denoiser::new(cfg.clone())?;
    let mut lm = cfg
        .loop_config()
        .map(|_| tetrad_denoise::LoopDenoiser::from_denoiser(Denoiser::new(cfg.clone())?))
        .transpose()?;
    let mut tally = crate::reference::ModalTally::default();
    for (i, f) in lf.noisy.axis_iter(Axis(0)).enumerate() {
        let out = match &mut lm {
            Some(lm) => lm.denoise(f)?.frame,
            None => den.denoise(f)?.frame,
        };
        let m0 = proj.project(&noiseless_slopes.row(i).to_vec());
        let mn = proj.project(&lf.geometry.slopes(f)?);
        let md = proj.project(&lf.geometry.slopes(out.view())?);
        tally.add(
            &m0,
            &mn,
            &md,
            lf.geometry.valid_flux(out.view()) - noiseless_flux[i],
        );
    }
    Ok(tally)
}
