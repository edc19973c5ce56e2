//! The SCAO closed loop: atmosphere → pupil − DM → modulated PyWFS → detector → frame hook →
//! slopes (normalised by the frame's, a running-mean or the calibrated flux) → modal
//! reconstructor → controller ([`crate::control::Controller`]: integrator by default) → DM
//! (two-frame delay); science residual and Strehl.
//!
//! Timing convention (two-frame delay): the frame read at step t is reconstructed at the end of
//! step t; the new command reaches the DM at the start of step t + 2 (one frame of integration,
//! one of computation), so the DM seen at step t carries the measurements up to step t − 2.
//!
//! Strehl: `sr_marechal_2200nm = exp(−(2π·RMS/2.2 µm)²)` with RMS the root mean square over the
//! recorded steps of the piston-removed residual RMS (the paper's convention), and
//! `sr_long_exposure_k`, the on-axis value of the long-exposure K-band PSF over the diffraction
//! limit (mean over steps of |⟨A·exp(iφ)⟩|² / ⟨A⟩²).

use std::path::PathBuf;

use ndarray::ArrayViewMut2;
use rand::SeedableRng;
use rand_distr::Normal;
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

use crate::atmosphere::{Atmosphere, AtmosphereConfig};
use crate::control::{Controller, ModalTelemetry};
use crate::dm::{Dm, DmConfig};
use crate::linalg::LeastSquares;
use crate::pyramid::{Photometry, Pyramid, PyramidConfig, TelescopeConfig};
use crate::slopes::SlopeGeometry;

/// Errors of the simulator.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A configuration value is out of range.
    #[error("config key '{key}': {reason}")]
    Config {
        /// Key.
        key: String,
        /// What is wrong.
        reason: String,
    },
    /// A file could not be read.
    #[error("{path}: {reason}")]
    File {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// Slope geometry.
    #[error(transparent)]
    Slopes(#[from] crate::slopes::SlopeError),
    /// Calibration failed.
    #[error("calibration: {0}")]
    Calibration(String),
    /// The frame processor failed.
    #[error("frame processor '{name}' at step {step}: {reason}")]
    Processor {
        /// Processor name.
        name: String,
        /// Loop step.
        step: usize,
        /// What it said.
        reason: String,
    },
}

/// Detector parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectorConfig {
    /// Gaussian read-out noise (e- RMS).
    pub ron: f64,
    /// Round the read noise to whole electrons, as OOPAO does (variance 1.083 e-² at 1 e-).
    pub round_read_noise: bool,
    /// Poisson photon noise.
    pub photon_noise: bool,
    /// EMCCD multiplication gain G (1 = no EM register; see [`crate::detector`]).
    #[serde(default = "one")]
    pub em_gain: f64,
    /// Dark current (e- per pixel per frame); its mean is subtracted, its shot noise stays.
    #[serde(default)]
    pub dark_current: f64,
    /// Sky background (e- per pixel per frame); subtracted like the dark.
    #[serde(default)]
    pub background: f64,
    /// Number of hot pixels (positions drawn from the noise seed).
    #[serde(default)]
    pub hot_pixels: usize,
    /// Extra dark current of a hot pixel (e- per frame, not subtracted).
    #[serde(default = "default_hot_rate")]
    pub hot_pixel_rate: f64,
    /// Number of dead pixels (read 0).
    #[serde(default)]
    pub dead_pixels: usize,
    /// ADC step in e- per ADU at the amplifier (0 = no quantisation).
    #[serde(default)]
    pub adc_step: f64,
    /// ADC bits (signed range).
    #[serde(default = "default_adc_bits")]
    pub adc_bits: u32,
}

fn one() -> f64 {
    1.0
}
fn default_hot_rate() -> f64 {
    200.0
}
fn default_adc_bits() -> u32 {
    16
}

/// Where the modal basis comes from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case", tag = "kind")]
pub enum ModalBasisConfig {
    /// Karhunen–Loève modes of the DM from von Kármán statistics (see [`crate::kl`]).
    Kl,
    /// Modes-to-commands matrix `[actuators, modes]` from a `.npy` file (e.g. OOPAO's M2C_KL).
    File {
        /// The `.npy` file (f32 or f64).
        path: PathBuf,
    },
}

/// Control parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControlConfig {
    /// Integrator gain.
    pub gain: f64,
    /// Loop delay in frames (≥ 1).
    pub delay: usize,
    /// Controlled modes; `None`: the paper's Table 2 for the magnitude and frame rate.
    pub modes: Option<usize>,
    /// Modal basis.
    pub modal_basis: ModalBasisConfig,
    /// Push-pull amplitude of the interaction matrix (m RMS of mode).
    pub push_pull: f64,
    /// Modulation (λ/D) of the frame used to select valid pixels.
    pub valid_modulation: f64,
    /// Light ratio of that selection (fraction of the brightest pixel of the 4-pupil sum).
    pub valid_light_ratio: f64,
    /// The controller (`{ kind = "integrator" }`: one gain, `gain` — default;
    /// `{ kind = "gains", gains = [...] }`: per-mode integrator gains, one per controlled mode;
    /// `{ kind = "close", ... }`: CLOSE online per-mode gains, see [`crate::control`]).
    #[serde(default)]
    pub controller: ControllerConfig,
    /// Slope normalisation (`frame`: the measured mean valid intensity of each frame — OOPAO's
    /// and the default —, `mean`: a running mean of it, `calibrated`: the expected one from the
    /// calibration and the star's photon count).
    #[serde(default)]
    pub normalisation: Normalisation,
    /// A step whose residual RMS exceeds this (nm), or whose commands are not finite, marks the
    /// loop as diverged and ends the run (see [`RunResult::diverged`]).
    #[serde(default = "default_divergence_nm")]
    pub divergence_nm: f64,
}

fn default_divergence_nm() -> f64 {
    20_000.0
}

/// Which controller runs the loop ([`ControlConfig::controller`]).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case", tag = "kind")]
pub enum ControllerConfig {
    /// Integrator with the one gain `control.gain` (the paper).
    #[default]
    Integrator,
    /// Integrator with per-mode gains (one per controlled mode; `control.gain` is not used).
    Gains {
        /// Gain of each controlled mode (finite, ≥ 0).
        gains: Vec<f64>,
    },
    /// CLOSE: per-mode gains driven online by the lag autocorrelation of the measurements.
    Close(crate::control::CloseConfig),
}

impl ControllerConfig {
    /// The controller for a loop with integrator gain `gain`.
    pub fn build(&self, gain: f64) -> Result<Box<dyn Controller>, SimError> {
        let ctl = |e: crate::control::ControlError| SimError::Config {
            key: "control.controller".into(),
            reason: e.to_string(),
        };
        Ok(match self {
            ControllerConfig::Integrator => Box::new(crate::control::Integrator::new(gain)),
            ControllerConfig::Gains { gains } => {
                Box::new(crate::control::ModalGains::new(gains.clone()).map_err(ctl)?)
            }
            ControllerConfig::Close(c) => {
                Box::new(crate::control::Close::new(c.clone()).map_err(ctl)?)
            }
        })
    }
}

/// How slopes are normalised ([`ControlConfig::normalisation`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Normalisation {
    /// The mean valid-pixel intensity of each frame (OOPAO; noisy at low flux).
    #[default]
    Frame,
    /// A running mean of the measured mean valid intensity: the plain mean over the first
    /// 100 frames, then an exponential mean with weight 1/100 (time constant 0.1 s at 1 kHz).
    Mean,
    /// The expected mean valid intensity: the calibration frame's (flat wavefront) scaled to the
    /// star's photon count. No noise, but it does not follow the seeing or the residual.
    Calibrated,
}

/// Science path parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScienceConfig {
    /// Wavelength of the Strehl ratios (m).
    pub wavelength: f64,
}

/// Run parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// Guide-star magnitude.
    pub magnitude: f64,
    /// Loop steps.
    pub iterations: usize,
    /// First steps left out of the statistics.
    pub discard: usize,
    /// Seed of the atmosphere.
    pub atmosphere_seed: u64,
    /// Seed of the detector noise.
    pub noise_seed: u64,
}

/// A complete SCAO configuration (presets are TOML files of this).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScaoConfig {
    /// Telescope.
    pub telescope: TelescopeConfig,
    /// Atmosphere.
    pub atmosphere: AtmosphereConfig,
    /// Photometry.
    pub photometry: Photometry,
    /// Pyramid WFS.
    pub pyramid: PyramidConfig,
    /// Deformable mirror.
    pub dm: DmConfig,
    /// Detector.
    pub detector: DetectorConfig,
    /// Control.
    pub control: ControlConfig,
    /// Science path.
    pub science: ScienceConfig,
    /// Run.
    pub run: RunConfig,
}

/// The paper's Table 2: KL modes controlled by magnitude at 250, 500 and 1000 Hz.
pub fn paper_modes(magnitude: f64, frequency: f64) -> usize {
    const MAGS: [f64; 10] = [10.0, 12.0, 13.0, 14.0, 14.5, 15.0, 15.5, 16.0, 16.5, 17.0];
    const T250: [usize; 10] = [300, 275, 270, 220, 200, 175, 130, 90, 60, 40];
    const T500: [usize; 10] = [340, 340, 271, 250, 200, 130, 90, 60, 40, 20];
    const T1K: [usize; 10] = [340, 330, 225, 125, 100, 70, 40, 20, 10, 10];
    let table = if frequency < 375.0 {
        &T250
    } else if frequency < 750.0 {
        &T500
    } else {
        &T1K
    };
    // the row of the nearest tabulated magnitude at or below (brighter side when between)
    let mut idx = 0;
    for (i, m) in MAGS.iter().enumerate() {
        if magnitude + 1e-9 >= *m {
            idx = i;
        }
    }
    table[idx]
}

/// Several estimates of one frame and, for every controlled mode, the estimate its modal
/// measurement is taken from (a per-mode α scheme: [`FrameProcessor::process_modal`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ModalFrames {
    /// The estimates.
    pub frames: Vec<ndarray::Array2<f32>>,
    /// For each controlled mode, the index of its estimate in `frames`, or `None` for the frame
    /// as the processor left it (the noisy frame, for a processor that does not change it).
    pub mode_source: Vec<Option<usize>>,
}

/// Something that processes a detector frame before slopes (a denoiser, a calibration…).
pub trait FrameProcessor: Send {
    /// Name for results and errors.
    fn name(&self) -> String;
    /// Process the frame in place (electrons, `[row, col]`).
    fn process(&mut self, frame: ArrayViewMut2<'_, f32>) -> Result<(), String>;
    /// The loop's entry point: process the frame in place (default: [`FrameProcessor::process`],
    /// one estimate for every mode) or return several estimates with the mode → estimate map
    /// ([`ModalFrames`], `n_modes` entries); the loop computes slopes and the modal measurement
    /// for each estimate and takes mode k from its own estimate.
    fn process_modal(
        &mut self,
        frame: ArrayViewMut2<'_, f32>,
        n_modes: usize,
    ) -> Result<Option<ModalFrames>, String> {
        let _ = n_modes;
        self.process(frame)?;
        Ok(None)
    }
    /// Tell the processor the magnitude of the run (for α tables by magnitude); default: ignored.
    fn set_magnitude(&mut self, magnitude: f64) {
        let _ = magnitude;
    }
}

/// The identity processor (the noisy loop).
#[derive(Debug, Default, Clone, Copy)]
pub struct NoProcessing;

impl FrameProcessor for NoProcessing {
    fn name(&self) -> String {
        "none".into()
    }
    fn process(&mut self, _frame: ArrayViewMut2<'_, f32>) -> Result<(), String> {
        Ok(())
    }
}

/// A calibrated system (everything but the run).
pub struct System {
    /// The configuration.
    pub config: ScaoConfig,
    /// Pyramid WFS.
    pub pyramid: Pyramid,
    /// DM.
    pub dm: Dm,
    /// Modes-to-commands `[actuators][modes]` row-major.
    pub m2c: Vec<f64>,
    /// Modes available.
    pub n_modes_available: usize,
    /// Controlled modes.
    pub n_modes: usize,
    /// Slope geometry (valid pixels and reference slopes).
    pub geometry: SlopeGeometry,
    /// Interaction matrix `[slopes][modes]` row-major (controlled modes).
    pub interaction: Vec<f64>,
    /// Reconstructor.
    pub reconstructor: LeastSquares,
    /// Seconds spent calibrating (modal basis, valid pixels, reference, interaction matrix,
    /// reconstructor).
    pub calibration_s: f64,
    /// Seconds of that spent on the push-pull interaction matrix alone.
    pub interaction_matrix_s: f64,
    /// Mean valid-pixel intensity of the flat-wavefront calibration frame per photon (the
    /// `calibrated` slope normalisation).
    pub flat_norm_per_photon: f64,
}

/// Optional recordings of a run.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RunOptions {
    /// Accumulate the long-exposure science PSF (zero padding factor, e.g. 4 → λ/(4D) pixels).
    pub psf_padding: Option<usize>,
    /// Record the coefficients of the residual on the first N modes at every step.
    pub kl_coefficients: Option<usize>,
    /// Record the detector frames (noiseless expectation and the noisy frame the loop read,
    /// before the frame processor) every `stride` steps after the discarded ones.
    pub frame_stride: Option<usize>,
    /// Record modal telemetry of the controlled modes at every step (the true disturbance, the
    /// true residual and the measurement: what OMGI is trained on).
    pub telemetry: bool,
}

/// Detector frames recorded during a run ([`RunOptions::frame_stride`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RecordedFrames {
    /// Frame side (pixels); frames are `side × side`, row-major.
    pub side: usize,
    /// Loop step of each recorded frame.
    pub steps: Vec<usize>,
    /// Noise-free expected frames (e-), `[frames][side²]` concatenated.
    pub noiseless: Vec<f32>,
    /// The noisy frames as read (e-), same layout.
    pub noisy: Vec<f32>,
}

/// What [`RunOptions`] asked for.
#[derive(Clone, Debug, Default)]
pub struct Recordings {
    /// Long-exposure PSF at the science wavelength, centred, `side²`, in units of the
    /// diffraction-limited peak (its maximum is the long-exposure peak Strehl ratio).
    pub psf: Option<(usize, Vec<f64>)>,
    /// Residual modal coefficients (m RMS), `[steps][modes]`.
    pub kl_coefficients: Option<(usize, Vec<f32>)>,
    /// Detector frames.
    pub frames: Option<RecordedFrames>,
    /// Modal telemetry ([`RunOptions::telemetry`]): the atmosphere's and the residual's
    /// coefficients on the controlled modes (m RMS) and the modal measurement, every step.
    pub telemetry: Option<ModalTelemetry>,
}

/// Per-run results.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct RunResult {
    /// Frame processor.
    pub processor: String,
    /// Maréchal SR at the science wavelength (fraction).
    pub sr_marechal_2200nm: f64,
    /// Long-exposure on-axis K-band SR (fraction).
    pub sr_long_exposure_k: f64,
    /// RMS over the recorded steps of the residual RMS (nm).
    pub residual_rms_nm: f64,
    /// Residual RMS of every step (nm).
    pub residual_rms_nm_per_step: Vec<f64>,
    /// Median wall time of one loop step (ms).
    pub ms_per_iteration_median: f64,
    /// Mean photons per frame (noise-free expectation).
    pub photons_per_frame_mean: f64,
    /// Controlled modes.
    pub modes: usize,
    /// Controller.
    pub controller: String,
    /// The controller's per-mode gains at the end of the run.
    pub final_gains: Vec<f64>,
    /// The loop diverged (a residual above `control.divergence_nm`, or non-finite commands) and
    /// was stopped: the Strehl ratios are then 0 and the residual RMS is that of the steps run.
    pub diverged: bool,
    /// The step at which it diverged.
    pub diverged_step: Option<usize>,
}

fn read_npy_f64(path: &PathBuf) -> Result<(Vec<usize>, Vec<f64>), SimError> {
    let err = |reason: String| SimError::File {
        path: path.clone(),
        reason,
    };
    let bytes = std::fs::read(path).map_err(|e| err(e.to_string()))?;
    let npy = npyz::NpyFile::new(&bytes[..]).map_err(|e| err(e.to_string()))?;
    let shape: Vec<usize> = npy.shape().iter().map(|&s| s as usize).collect();
    let size = match npy.dtype() {
        npyz::DType::Plain(ts) if ts.type_char() == npyz::TypeChar::Float => ts.size_field(),
        _ => 0,
    };
    let v = match size {
        4 => npy
            .into_vec::<f32>()
            .map_err(|e| err(e.to_string()))?
            .into_iter()
            .map(f64::from)
            .collect(),
        8 => npy.into_vec::<f64>().map_err(|e| err(e.to_string()))?,
        _ => return Err(err("expected a float32 or float64 array".into())),
    };
    Ok((shape, v))
}

impl System {
    /// The detector's bad pixels (hot or dead) of a run with this system's seeds, `[d, d]`
    /// (`true` = bad), e.g. for the denoiser's bad-pixel map.
    pub fn bad_pixel_map(&self) -> ndarray::Array2<bool> {
        let d = self.pyramid.detector_size();
        let map = crate::detector::defect_map(&self.config.detector, d, self.config.run.noise_seed);
        ndarray::Array2::from_shape_fn((d, d), |(r, c)| {
            map[r * d + c] != crate::detector::Defect::Good
        })
    }

    /// Build and calibrate.
    pub fn new(config: ScaoConfig) -> Result<Self, SimError> {
        let t0 = std::time::Instant::now();
        let tel = &config.telescope;
        let bad = |key: &str, reason: String| {
            Err(SimError::Config {
                key: key.into(),
                reason,
            })
        };
        config.validate()?;
        let pyramid = Pyramid::new(&config.pyramid, tel, config.photometry.wavelength);
        let dm = Dm::new(&config.dm, tel);
        let (m2c, n_avail) = match &config.control.modal_basis {
            ModalBasisConfig::Kl => crate::kl::kl_modes(&dm, tel, config.atmosphere.l0)
                .map_err(SimError::Calibration)?,
            ModalBasisConfig::File { path } => {
                let (shape, v) = read_npy_f64(path)?;
                if shape.len() != 2 || shape[0] != dm.n_actuators() {
                    return Err(SimError::File {
                        path: path.clone(),
                        reason: format!("shape {shape:?}, expected [{}, modes]", dm.n_actuators()),
                    });
                }
                (v, shape[1])
            }
        };
        let n_modes = config
            .control
            .modes
            .unwrap_or_else(|| paper_modes(config.run.magnitude, tel.frequency))
            .min(n_avail);
        if n_modes == 0 {
            return bad("control.modes", "no mode to control".into());
        }
        // valid pixels: the 4-pupil sum of a frame at large modulation, above a light ratio
        let d = pyramid.detector_size();
        let res = tel.resolution;
        let flat = vec![0.0; res * res];
        let big = Pyramid::new(
            &PyramidConfig {
                modulation: config.control.valid_modulation,
                ..config.pyramid.clone()
            },
            tel,
            config.photometry.wavelength,
        );
        let f_big = big.frame(&flat, 1.0);
        let p = res / config.pyramid.binning;
        let (n_fft, shift, bin) = (
            config.pyramid.fft_size,
            config.pyramid.face_shift,
            config.pyramid.binning,
        );
        let starts = (
            (n_fft / 2 - shift) / bin - p / 2,
            (n_fft / 2 + shift) / bin - p / 2,
        );
        let (a, b) = starts;
        let quad = |f: &[f64], r: usize, c: usize| {
            f[(a + r) * d + a + c]
                + f[(a + r) * d + b + c]
                + f[(b + r) * d + b + c]
                + f[(b + r) * d + a + c]
        };
        let max = (0..p * p)
            .map(|k| quad(&f_big, k / p, k % p))
            .fold(0.0, f64::max);
        let mut mask = ndarray::Array2::from_elem((d, d), false);
        for r in 0..p {
            for c in 0..p {
                if quad(&f_big, r, c) >= config.control.valid_light_ratio * max {
                    for (r0, c0) in [(a, a), (a, b), (b, b), (b, a)] {
                        mask[[r0 + r, c0 + c]] = true;
                    }
                }
            }
        }
        let zero_ref = ndarray::Array2::<f32>::zeros((2 * p, p));
        let mut geometry = SlopeGeometry::from_mask(mask.view(), zero_ref.view(), p, starts)?;
        let flat_frame = pyramid.frame(&flat, 1.0);
        let fv = frame_view(&flat_frame, d);
        geometry.reference = geometry.slopes_checked(fv.view())?;
        let flat_norm_per_photon = geometry.valid_flux(fv.view()) / geometry.n_valid() as f64;
        // interaction matrix, push-pull on the controlled modes
        let na = dm.n_actuators();
        let ns = geometry.reference.len();
        let amp = config.control.push_pull;
        let t_im = std::time::Instant::now();
        use rayon::prelude::*;
        let columns: Vec<Result<Vec<f64>, SimError>> = (0..n_modes)
            .into_par_iter()
            .map(|k| {
                // the pull is the push with the opposite sign: one DM evaluation per mode
                let mut opd = vec![0.0; res * res];
                let cmd: Vec<f64> = (0..na).map(|i| amp * m2c[i * n_avail + k]).collect();
                dm.opd_into(&cmd, &mut opd);
                let mut slopes = [vec![], vec![]];
                for (si, sign) in [1.0, -1.0].iter().enumerate() {
                    let signed: Vec<f64> = opd.iter().map(|o| sign * o).collect();
                    let f = pyramid.frame(&signed, 1.0);
                    slopes[si] = geometry.slopes_checked(frame_view(&f, d).view())?;
                }
                Ok((0..ns)
                    .map(|i| (slopes[0][i] - slopes[1][i]) / (2.0 * amp))
                    .collect())
            })
            .collect();
        let mut interaction = vec![0.0; ns * n_modes];
        for (k, col) in columns.into_iter().enumerate() {
            for (i, v) in col?.into_iter().enumerate() {
                interaction[i * n_modes + k] = v;
            }
        }
        let interaction_matrix_s = t_im.elapsed().as_secs_f64();
        let reconstructor = LeastSquares::new(&interaction, ns, n_modes)
            .map_err(|e| SimError::Calibration(e.to_string()))?;
        Ok(System {
            config,
            pyramid,
            dm,
            m2c,
            n_modes_available: n_avail,
            n_modes,
            geometry,
            interaction,
            reconstructor,
            calibration_s: t0.elapsed().as_secs_f64(),
            interaction_matrix_s,
            flat_norm_per_photon,
        })
    }

    /// Photons per frame at the configured magnitude.
    pub fn photons_per_frame(&self) -> f64 {
        self.config
            .photometry
            .photons_per_frame(self.config.run.magnitude, &self.config.telescope)
    }

    /// Run the loop with a frame processor (atmosphere and noise from the run seeds, so two runs
    /// with different processors see the same turbulence: paired comparisons).
    pub fn run(
        &self,
        processor: &mut dyn FrameProcessor,
        progress: impl FnMut(usize),
    ) -> Result<RunResult, SimError> {
        Ok(self
            .run_with(processor, &RunOptions::default(), progress)?
            .0)
    }

    /// [`System::run`] with optional recordings (PSF, residual modal coefficients, telemetry),
    /// with the controller of the configuration (`control.controller`).
    pub fn run_with(
        &self,
        processor: &mut dyn FrameProcessor,
        options: &RunOptions,
        progress: impl FnMut(usize),
    ) -> Result<(RunResult, Recordings), SimError> {
        let mut controller = self
            .config
            .control
            .controller
            .build(self.config.control.gain)?;
        self.run_controlled(processor, controller.as_mut(), options, progress)
    }

    /// The loop with any controller. One step is a chain of stages, each a method of its own:
    /// atmosphere and DM → residual ([`System::residual_into`]) → science metrics → WFS frame
    /// and detector ([`System::read_frame`]) → frame processor → slopes → modal measurement
    /// ([`System::measure`]) → controller ([`Controller::update`]) → DM commands
    /// ([`System::apply_increment`], through the delay line).
    pub fn run_controlled(
        &self,
        processor: &mut dyn FrameProcessor,
        controller: &mut dyn Controller,
        options: &RunOptions,
        mut progress: impl FnMut(usize),
    ) -> Result<(RunResult, Recordings), SimError> {
        let cfg = &self.config;
        let tel = &cfg.telescope;
        let res = tel.resolution;
        let d = self.pyramid.detector_size();
        let atm = Atmosphere::new(cfg.atmosphere.clone(), tel.pixel(), cfg.run.atmosphere_seed);
        let mut rng = Pcg64Mcg::seed_from_u64(cfg.run.noise_seed);
        let ron = Normal::new(0.0, cfg.detector.ron.max(0.0)).map_err(|e| SimError::Config {
            key: "detector.ron".into(),
            reason: e.to_string(),
        })?;
        let photons = self.photons_per_frame();
        let na = self.dm.n_actuators();
        let nm = self.n_modes;
        controller.reset(nm).map_err(|e| SimError::Config {
            key: "control.controller".into(),
            reason: e.to_string(),
        })?;
        processor.set_magnitude(cfg.run.magnitude);
        let pupil = tel.pupil();
        let pupil_px: Vec<usize> = (0..res * res).filter(|&p| pupil[p] > 0.0).collect();
        let mut atm_opd = vec![0.0; res * res];
        let mut dm_opd = vec![0.0; res * res];
        let mut residual = vec![0.0; res * res];
        let mut cmd = vec![0.0; na];
        let mut increment = vec![0.0; nm];
        let mut pending: std::collections::VecDeque<Vec<f64>> =
            (0..cfg.control.delay - 1).map(|_| vec![0.0; na]).collect();
        let mut applied = vec![0.0; na];
        let mut rms_steps = Vec::with_capacity(cfg.run.iterations);
        let mut times = Vec::with_capacity(cfg.run.iterations);
        let mut le_sum = 0.0;
        let k_sci = 2.0 * std::f64::consts::PI / cfg.science.wavelength;
        let mut norm = SlopeNorm::new(cfg.control.normalisation, self.calibrated_norm(photons));
        // optional recordings
        let mut psf = options
            .psf_padding
            .map(|pad| PsfAccumulator::new(res, pad.max(1), &pupil));
        let n_rec = options
            .kl_coefficients
            .map(|n| n.min(self.n_modes_available));
        let n_opd = n_rec
            .unwrap_or(0)
            .max(if options.telemetry { nm } else { 0 });
        let mode_opd = self.mode_opds(n_opd);
        let mut coeffs: Vec<f32> = Vec::new();
        let mut telemetry = options.telemetry.then(|| ModalTelemetry {
            n_modes: nm,
            ..Default::default()
        });
        let mut frame_rec = options.frame_stride.map(|_| RecordedFrames {
            side: d,
            ..Default::default()
        });
        let defects = crate::detector::defect_map(&cfg.detector, d, cfg.run.noise_seed);
        let mut diverged_step = None;
        for step in 0..cfg.run.iterations {
            let t0 = std::time::Instant::now();
            self.residual_into(
                &atm,
                step,
                &applied,
                (&mut atm_opd, &mut dm_opd, &mut residual),
            );
            // science: piston-removed residual
            let mean = pupil_px.iter().map(|&p| residual[p]).sum::<f64>() / pupil_px.len() as f64;
            let var = pupil_px
                .iter()
                .map(|&p| (residual[p] - mean).powi(2))
                .sum::<f64>()
                / pupil_px.len() as f64;
            let rms = var.sqrt() * 1e9;
            if !(rms.is_finite() && rms <= cfg.control.divergence_nm) {
                diverged_step = Some(step);
                break;
            }
            rms_steps.push(rms);
            if step >= cfg.run.discard {
                let (mut re, mut im) = (0.0, 0.0);
                for &p in &pupil_px {
                    let ph = k_sci * (residual[p] - mean);
                    re += ph.cos();
                    im += ph.sin();
                }
                let n = pupil_px.len() as f64;
                le_sum += (re * re + im * im) / (n * n);
                if let Some(acc) = psf.as_mut() {
                    acc.add(&residual, mean, k_sci);
                }
            }
            for m in &mode_opd[..n_rec.unwrap_or(0)] {
                coeffs.push(project(&residual, m, &pupil_px) as f32);
            }
            // WFS frame and detector
            let (expected, mut frame) =
                self.read_frame(&residual, photons, &defects, &mut rng, &ron);
            if let (Some(rec), Some(stride)) = (frame_rec.as_mut(), options.frame_stride)
                && step >= cfg.run.discard
                && (step - cfg.run.discard).is_multiple_of(stride.max(1))
            {
                rec.steps.push(step);
                rec.noiseless.extend(expected.iter().map(|&e| e as f32));
                rec.noisy.extend(frame.iter().copied());
            }
            let modal = self.measure(processor, &mut frame, &mut norm, step)?;
            if let Some(tm) = telemetry.as_mut() {
                for m in &mode_opd[..nm] {
                    tm.pol.push(project(&atm_opd, m, &pupil_px));
                    tm.residual.push(project(&residual, m, &pupil_px));
                }
                tm.measurement.extend_from_slice(&modal);
            }
            let factor = controller.update(&modal, &mut increment);
            self.apply_increment(&increment, factor, &mut cmd);
            if !cmd.iter().all(|c| c.is_finite()) {
                diverged_step = Some(step);
                break;
            }
            pending.push_back(cmd.clone());
            applied = pending.pop_front().unwrap_or_default();
            times.push(t0.elapsed().as_secs_f64() * 1e3);
            progress(step);
        }
        let diverged = diverged_step.is_some();
        let recorded = &rms_steps[cfg.run.discard.min(rms_steps.len())..];
        let rms = if diverged {
            // every step that ran (the recorded ones may be none)
            (rms_steps.iter().map(|r| r * r).sum::<f64>() / rms_steps.len().max(1) as f64).sqrt()
        } else {
            (recorded.iter().map(|r| r * r).sum::<f64>() / recorded.len().max(1) as f64).sqrt()
        };
        let sr = if diverged {
            0.0
        } else {
            (-(2.0 * std::f64::consts::PI * rms * 1e-9 / cfg.science.wavelength).powi(2)).exp()
        };
        times.sort_by(f64::total_cmp);
        let result = RunResult {
            processor: processor.name(),
            sr_marechal_2200nm: sr,
            sr_long_exposure_k: if diverged {
                0.0
            } else {
                le_sum / recorded.len().max(1) as f64
            },
            residual_rms_nm: rms,
            residual_rms_nm_per_step: rms_steps,
            ms_per_iteration_median: times.get(times.len() / 2).copied().unwrap_or(0.0),
            photons_per_frame_mean: photons,
            modes: nm,
            controller: controller.name(),
            final_gains: controller.gains(),
            diverged,
            diverged_step,
        };
        let rec = Recordings {
            psf: psf.map(|a| a.finish()),
            kl_coefficients: n_rec.map(|n| (n, coeffs)),
            frames: frame_rec,
            telemetry,
        };
        Ok((result, rec))
    }

    /// Stage 1: the atmosphere at step `step`, the DM shape of the applied commands, and the
    /// residual `atmosphere − DM` (buffers: atmosphere, DM, residual OPD).
    pub fn residual_into(
        &self,
        atm: &Atmosphere,
        step: usize,
        applied: &[f64],
        (atm_opd, dm_opd, residual): (&mut [f64], &mut [f64], &mut [f64]),
    ) {
        let tel = &self.config.telescope;
        let res = tel.resolution;
        let t = step as f64 / tel.frequency;
        atm.opd_into(t, res, atm_opd);
        self.dm.opd_into(applied, dm_opd);
        for p in 0..res * res {
            residual[p] = atm_opd[p] - dm_opd[p];
        }
    }

    /// Stage 2: the WFS frame of a residual — the noiseless expectation (e-) and the frame the
    /// detector reads (photon and read noise and the detector effects of the config).
    pub fn read_frame(
        &self,
        residual: &[f64],
        photons: f64,
        defects: &[crate::detector::Defect],
        rng: &mut Pcg64Mcg,
        ron: &Normal<f64>,
    ) -> (Vec<f64>, ndarray::Array2<f32>) {
        let d = self.pyramid.detector_size();
        let expected = self.pyramid.frame(residual, photons);
        let mut frame = ndarray::Array2::<f32>::zeros((d, d));
        for ((f, &e), &defect) in frame.iter_mut().zip(&expected).zip(defects) {
            let v = crate::detector::read_pixel(&self.config.detector, e, defect, rng, ron);
            *f = v as f32;
        }
        (expected, frame)
    }

    /// Stage 3: frame processor → slopes (with the loop's normalisation) → modal measurement.
    /// With a processor that returns several estimates ([`ModalFrames`]) each estimate is
    /// reconstructed and mode k is taken from its own estimate.
    fn measure(
        &self,
        processor: &mut dyn FrameProcessor,
        frame: &mut ndarray::Array2<f32>,
        norm: &mut SlopeNorm,
        step: usize,
    ) -> Result<Vec<f64>, SimError> {
        let modal_frames = processor
            .process_modal(frame.view_mut(), self.n_modes)
            .map_err(|reason| SimError::Processor {
                name: processor.name(),
                step,
                reason,
            })?;
        let divisor = norm.update(&self.geometry, frame.view());
        let reconstruct = |f: ndarray::ArrayView2<'_, f32>| -> Result<Vec<f64>, SimError> {
            let s = match divisor {
                None => self.geometry.slopes(f)?,
                Some(n) => self.geometry.slopes_with_norm(f, n)?,
            };
            Ok(self.reconstructor.solve(&s))
        };
        let Some(mf) = modal_frames else {
            return reconstruct(frame.view());
        };
        if mf.mode_source.len() != self.n_modes
            || mf
                .mode_source
                .iter()
                .any(|s| s.is_some_and(|i| i >= mf.frames.len()))
        {
            return Err(SimError::Processor {
                name: processor.name(),
                step,
                reason: format!(
                    "modal estimates: {} mode sources over {} estimates for {} modes",
                    mf.mode_source.len(),
                    mf.frames.len(),
                    self.n_modes
                ),
            });
        }
        // the frame as the processor left it is reconstructed only when a mode is taken from it
        let primary = if mf.mode_source.iter().any(Option::is_none) {
            reconstruct(frame.view())?
        } else {
            Vec::new()
        };
        let others = mf
            .frames
            .iter()
            .map(|f| reconstruct(f.view()))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(mf
            .mode_source
            .iter()
            .enumerate()
            .map(|(k, src)| match src {
                None => primary[k],
                Some(i) => others[*i][k],
            })
            .collect())
    }

    /// Stage 5: `cmd += factor · M2C · increment` on the controlled modes.
    fn apply_increment(&self, increment: &[f64], factor: f64, cmd: &mut [f64]) {
        let (nm, na_modes) = (self.n_modes, self.n_modes_available);
        for (i, c) in cmd.iter_mut().enumerate() {
            let row = &self.m2c[i * na_modes..i * na_modes + nm];
            let mut u = 0.0;
            for (m, r) in increment.iter().zip(row) {
                u += m * r;
            }
            // residual = atmosphere − DM, so the DM follows the reconstructed modes
            *c += factor * u;
        }
    }

    /// The OPD of the first `n` modes of the basis.
    fn mode_opds(&self, n: usize) -> Vec<Vec<f64>> {
        let res = self.config.telescope.resolution;
        let na = self.dm.n_actuators();
        (0..n)
            .map(|k| {
                let cmd: Vec<f64> = (0..na)
                    .map(|i| self.m2c[i * self.n_modes_available + k])
                    .collect();
                let mut o = vec![0.0; res * res];
                self.dm.opd_into(&cmd, &mut o);
                o
            })
            .collect()
    }

    /// The slope divisor (mean valid intensity) of a flat wavefront at `photons` per frame.
    pub fn calibrated_norm(&self, photons: f64) -> f64 {
        self.flat_norm_per_photon * photons
    }
}

/// Coefficient of a field on a mode (mean over the pupil pixels of field × mode; the modes have
/// 1 m RMS, so this is the mode's amplitude in m RMS for orthonormal modes).
fn project(field: &[f64], mode: &[f64], pupil_px: &[usize]) -> f64 {
    pupil_px.iter().map(|&p| field[p] * mode[p]).sum::<f64>() / pupil_px.len() as f64
}

/// The slope divisor of the loop's [`Normalisation`].
#[derive(Clone, Debug)]
struct SlopeNorm {
    kind: Normalisation,
    calibrated: f64,
    count: usize,
    mean: f64,
}

impl SlopeNorm {
    const WARMUP: usize = 100;

    fn new(kind: Normalisation, calibrated: f64) -> Self {
        SlopeNorm {
            kind,
            calibrated,
            count: 0,
            mean: 0.0,
        }
    }

    /// The divisor for this frame (None: the frame's own, the default path).
    fn update(
        &mut self,
        geometry: &SlopeGeometry,
        frame: ndarray::ArrayView2<'_, f32>,
    ) -> Option<f64> {
        match self.kind {
            Normalisation::Frame => None,
            Normalisation::Calibrated => Some(self.calibrated),
            Normalisation::Mean => {
                let measured = geometry.valid_flux(frame) / geometry.n_valid() as f64;
                self.count += 1;
                let w = 1.0 / self.count.min(Self::WARMUP) as f64;
                self.mean += w * (measured - self.mean);
                Some(self.mean)
            }
        }
    }
}

/// Long-exposure PSF: |FFT(pupil · exp(iφ))|² summed over steps on a zero-padded grid.
struct PsfAccumulator {
    res: usize,
    side: usize,
    pupil: Vec<f64>,
    sum: Vec<f64>,
    steps: usize,
    fft: std::sync::Arc<dyn rustfft::Fft<f64>>,
}

impl PsfAccumulator {
    fn new(res: usize, pad: usize, pupil: &[f64]) -> Self {
        let side = res * pad;
        let mut planner = rustfft::FftPlanner::<f64>::new();
        PsfAccumulator {
            res,
            side,
            pupil: pupil.to_vec(),
            sum: vec![0.0; side * side],
            steps: 0,
            fft: planner.plan_fft_forward(side),
        }
    }

    fn add(&mut self, residual: &[f64], mean: f64, k: f64) {
        use rustfft::num_complex::Complex;
        let (n, res) = (self.side, self.res);
        let mut buf = vec![Complex::new(0.0, 0.0); n * n];
        for i in 0..res {
            for j in 0..res {
                let a = self.pupil[i * res + j];
                if a > 0.0 {
                    buf[i * n + j] = Complex::from_polar(a, k * (residual[i * res + j] - mean));
                }
            }
        }
        crate::fft::fft2(self.fft.as_ref(), &mut buf, n, 0..res);
        for (s, c) in self.sum.iter_mut().zip(&buf) {
            *s += c.norm_sqr();
        }
        self.steps += 1;
    }

    /// Centred PSF normalised by the diffraction-limited peak (Σ pupil)² per step.
    fn finish(self) -> (usize, Vec<f64>) {
        let n = self.side;
        let a: f64 = self.pupil.iter().sum();
        let norm = 1.0 / (a * a * self.steps.max(1) as f64);
        let mut out = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                out[((i + n / 2) % n) * n + (j + n / 2) % n] = self.sum[i * n + j] * norm;
            }
        }
        (n, out)
    }
}

fn frame_view(f: &[f64], d: usize) -> ndarray::Array2<f32> {
    ndarray::Array2::from_shape_fn((d, d), |(r, c)| f[r * d + c] as f32)
}

/// The built-in presets (TOML), by name.
pub fn preset(name: &str) -> Option<&'static str> {
    match name {
        "vlt-paper" => Some(include_str!("../presets/vlt-paper.toml")),
        _ => None,
    }
}

impl ScaoConfig {
    /// Check the configuration without building anything: the checks [`System::new`] makes
    /// before it plans the sensor, the DM and the atmosphere (which allocate per the config);
    /// the error names the key. Parsing ([`ScaoConfig::from_toml_str`]) only checks the
    /// structure, so call this before relying on the values.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |key: &str, reason: String| {
            Err(SimError::Config {
                key: key.into(),
                reason,
            })
        };
        if self.telescope.resolution == 0 || self.pyramid.fft_size < self.telescope.resolution {
            return bad(
                "pyramid.fft_size",
                "must be at least telescope.resolution".into(),
            );
        }
        if self.pyramid.binning == 0 || !self.pyramid.fft_size.is_multiple_of(self.pyramid.binning)
        {
            return bad("pyramid.binning", "must divide pyramid.fft_size".into());
        }
        if self.control.delay == 0 {
            return bad("control.delay", "must be ≥ 1".into());
        }
        if self.run.iterations == 0 || self.run.discard >= self.run.iterations {
            return bad(
                "run.discard",
                format!(
                    "must be smaller than run.iterations ({} ≥ {})",
                    self.run.discard, self.run.iterations
                ),
            );
        }
        let positive = [
            ("telescope.diameter", self.telescope.diameter),
            ("telescope.frequency", self.telescope.frequency),
            ("atmosphere.r0", self.atmosphere.r0),
            ("atmosphere.l0", self.atmosphere.l0),
            ("photometry.wavelength", self.photometry.wavelength),
            ("science.wavelength", self.science.wavelength),
            ("control.push_pull", self.control.push_pull),
        ];
        for (key, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return bad(key, format!("must be finite and > 0, got {v}"));
            }
        }
        if !self.run.magnitude.is_finite() {
            return bad("run.magnitude", "must be finite".into());
        }
        if !(self.detector.ron.is_finite() && self.detector.ron >= 0.0) {
            return bad(
                "detector.ron",
                format!("must be finite and ≥ 0, got {}", self.detector.ron),
            );
        }
        if self.atmosphere.screen_pixels < self.telescope.resolution {
            return bad(
                "atmosphere.screen_pixels",
                "must be at least telescope.resolution".into(),
            );
        }
        if !(0.0..1.0).contains(&self.dm.coupling) || self.dm.coupling == 0.0 {
            return bad(
                "dm.coupling",
                format!("must be in (0, 1), got {}", self.dm.coupling),
            );
        }
        // the pupil images must fit the detector (`fft_size / binning` pixels across)
        let (n_fft, shift, bin) = (
            self.pyramid.fft_size,
            self.pyramid.face_shift,
            self.pyramid.binning,
        );
        let (d, p) = (n_fft / bin, self.telescope.resolution / bin);
        if let Err((key, reason)) = crate::detector::validate(&self.detector, d.saturating_mul(d)) {
            return bad(&key, reason);
        }
        if shift > n_fft / 2
            || (n_fft / 2 - shift) / bin < p / 2
            || (n_fft / 2 + shift) / bin + p / 2 > d
        {
            return bad(
                "pyramid.face_shift",
                "pupil images do not fit the detector".into(),
            );
        }
        Ok(())
    }

    /// Parse a TOML configuration (unknown keys are errors naming the key).
    pub fn from_toml_str(text: &str) -> Result<Self, SimError> {
        toml::from_str(text).map_err(|e| SimError::Config {
            key: "(toml)".into(),
            reason: e.to_string(),
        })
    }
}
