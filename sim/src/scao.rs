//! The SCAO closed loop: atmosphere → pupil − DM → modulated PyWFS → detector → frame hook →
//! slopes → modal reconstructor → integrator (two-frame delay) → DM; science residual and Strehl.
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

/// Something that processes a detector frame before slopes (a denoiser, a calibration…).
pub trait FrameProcessor: Send {
    /// Name for results and errors.
    fn name(&self) -> String;
    /// Process the frame in place (electrons, `[row, col]`).
    fn process(&mut self, frame: ArrayViewMut2<'_, f32>) -> Result<(), String>;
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
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Recordings {
    /// Long-exposure PSF at the science wavelength, centred, `side²`, in units of the
    /// diffraction-limited peak (its maximum is the long-exposure peak Strehl ratio).
    pub psf: Option<(usize, Vec<f64>)>,
    /// Residual modal coefficients (m RMS), `[steps][modes]`.
    pub kl_coefficients: Option<(usize, Vec<f32>)>,
    /// Detector frames.
    pub frames: Option<RecordedFrames>,
}

/// Per-run results.
#[derive(Clone, Debug, Serialize, PartialEq)]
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
        if tel.resolution == 0 || config.pyramid.fft_size < tel.resolution {
            return bad(
                "pyramid.fft_size",
                "must be at least telescope.resolution".into(),
            );
        }
        if config.pyramid.binning == 0
            || !config
                .pyramid
                .fft_size
                .is_multiple_of(config.pyramid.binning)
        {
            return bad("pyramid.binning", "must divide pyramid.fft_size".into());
        }
        if config.control.delay == 0 {
            return bad("control.delay", "must be ≥ 1".into());
        }
        if config.run.iterations == 0 || config.run.discard >= config.run.iterations {
            return bad(
                "run.discard",
                format!(
                    "must be smaller than run.iterations ({} ≥ {})",
                    config.run.discard, config.run.iterations
                ),
            );
        }
        let positive = [
            ("telescope.diameter", tel.diameter),
            ("telescope.frequency", tel.frequency),
            ("atmosphere.r0", config.atmosphere.r0),
            ("atmosphere.l0", config.atmosphere.l0),
            ("photometry.wavelength", config.photometry.wavelength),
            ("science.wavelength", config.science.wavelength),
            ("control.push_pull", config.control.push_pull),
        ];
        for (key, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return bad(key, format!("must be finite and > 0, got {v}"));
            }
        }
        if !config.run.magnitude.is_finite() {
            return bad("run.magnitude", "must be finite".into());
        }
        if !(config.detector.ron.is_finite() && config.detector.ron >= 0.0) {
            return bad(
                "detector.ron",
                format!("must be finite and ≥ 0, got {}", config.detector.ron),
            );
        }
        if let Err((key, reason)) = crate::detector::validate(&config.detector, usize::MAX) {
            return bad(&key, reason);
        }
        if config.atmosphere.screen_pixels < tel.resolution {
            return bad(
                "atmosphere.screen_pixels",
                "must be at least telescope.resolution".into(),
            );
        }
        if !(0.0..1.0).contains(&config.dm.coupling) || config.dm.coupling == 0.0 {
            return bad(
                "dm.coupling",
                format!("must be in (0, 1), got {}", config.dm.coupling),
            );
        }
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
        if let Err((key, reason)) = crate::detector::validate(&config.detector, d * d) {
            return bad(&key, reason);
        }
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
        if shift > n_fft / 2
            || (n_fft / 2 - shift) / bin < p / 2
            || (n_fft / 2 + shift) / bin + p / 2 > d
        {
            return bad(
                "pyramid.face_shift",
                "pupil images do not fit the detector".into(),
            );
        }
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

    /// [`System::run`] with optional recordings (PSF, residual modal coefficients).
    pub fn run_with(
        &self,
        processor: &mut dyn FrameProcessor,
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
        let pupil = tel.pupil();
        let pupil_px: Vec<usize> = (0..res * res).filter(|&p| pupil[p] > 0.0).collect();
        let mut atm_opd = vec![0.0; res * res];
        let mut dm_opd = vec![0.0; res * res];
        let mut residual = vec![0.0; res * res];
        let mut cmd = vec![0.0; na];
        let mut pending: std::collections::VecDeque<Vec<f64>> =
            (0..cfg.control.delay - 1).map(|_| vec![0.0; na]).collect();
        let mut applied = vec![0.0; na];
        let mut rms_steps = Vec::with_capacity(cfg.run.iterations);
        let mut times = Vec::with_capacity(cfg.run.iterations);
        let mut le_sum = 0.0;
        let k_sci = 2.0 * std::f64::consts::PI / cfg.science.wavelength;
        // optional recordings
        let mut psf = options
            .psf_padding
            .map(|pad| PsfAccumulator::new(res, pad.max(1), &pupil));
        let n_rec = options
            .kl_coefficients
            .map(|n| n.min(self.n_modes_available));
        let mode_opd: Vec<Vec<f64>> = match n_rec {
            Some(n) => (0..n)
                .map(|k| {
                    let cmd: Vec<f64> = (0..na)
                        .map(|i| self.m2c[i * self.n_modes_available + k])
                        .collect();
                    let mut o = vec![0.0; res * res];
                    self.dm.opd_into(&cmd, &mut o);
                    o
                })
                .collect(),
            None => Vec::new(),
        };
        let mut coeffs: Vec<f32> = Vec::new();
        let mut frame_rec = options.frame_stride.map(|_| RecordedFrames {
            side: d,
            ..Default::default()
        });
        let defects = crate::detector::defect_map(&cfg.detector, d, cfg.run.noise_seed);
        for step in 0..cfg.run.iterations {
            let t0 = std::time::Instant::now();
            let t = step as f64 / tel.frequency;
            atm.opd_into(t, res, &mut atm_opd);
            self.dm.opd_into(&applied, &mut dm_opd);
            for p in 0..res * res {
                residual[p] = atm_opd[p] - dm_opd[p];
            }
            // science: piston-removed residual
            let mean = pupil_px.iter().map(|&p| residual[p]).sum::<f64>() / pupil_px.len() as f64;
            let var = pupil_px
                .iter()
                .map(|&p| (residual[p] - mean).powi(2))
                .sum::<f64>()
                / pupil_px.len() as f64;
            rms_steps.push(var.sqrt() * 1e9);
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
            for m in &mode_opd {
                let c: f64 = pupil_px.iter().map(|&p| residual[p] * m[p]).sum::<f64>()
                    / pupil_px.len() as f64;
                coeffs.push(c as f32);
            }
            // WFS frame and detector
            let expected = self.pyramid.frame(&residual, photons);
            let mut frame = ndarray::Array2::<f32>::zeros((d, d));
            for ((f, &e), &defect) in frame.iter_mut().zip(&expected).zip(&defects) {
                let v = crate::detector::read_pixel(&cfg.detector, e, defect, &mut rng, &ron);
                *f = v as f32;
            }
            if let (Some(rec), Some(stride)) = (frame_rec.as_mut(), options.frame_stride)
                && step >= cfg.run.discard
                && (step - cfg.run.discard).is_multiple_of(stride.max(1))
            {
                rec.steps.push(step);
                rec.noiseless.extend(expected.iter().map(|&e| e as f32));
                rec.noisy.extend(frame.iter().copied());
            }
            processor
                .process(frame.view_mut())
                .map_err(|reason| SimError::Processor {
                    name: processor.name(),
                    step,
                    reason,
                })?;
            let s = self.geometry.slopes(frame.view())?;
            let modal = self.reconstructor.solve(&s);
            for (i, c) in cmd.iter_mut().enumerate() {
                let row = &self.m2c[i * self.n_modes_available..i * self.n_modes_available + nm];
                let mut u = 0.0;
                for (m, r) in modal.iter().zip(row) {
                    u += m * r;
                }
                // residual = atmosphere − DM, so the DM follows the reconstructed modes
                *c += cfg.control.gain * u;
            }
            pending.push_back(cmd.clone());
            applied = pending.pop_front().unwrap_or_default();
            times.push(t0.elapsed().as_secs_f64() * 1e3);
            progress(step);
        }
        let recorded = &rms_steps[cfg.run.discard.min(rms_steps.len())..];
        let rms =
            (recorded.iter().map(|r| r * r).sum::<f64>() / recorded.len().max(1) as f64).sqrt();
        let sr =
            (-(2.0 * std::f64::consts::PI * rms * 1e-9 / cfg.science.wavelength).powi(2)).exp();
        times.sort_by(f64::total_cmp);
        let result = RunResult {
            processor: processor.name(),
            sr_marechal_2200nm: sr,
            sr_long_exposure_k: le_sum / recorded.len().max(1) as f64,
            residual_rms_nm: rms,
            residual_rms_nm_per_step: rms_steps,
            ms_per_iteration_median: times.get(times.len() / 2).copied().unwrap_or(f64::NAN),
            photons_per_frame_mean: photons,
            modes: nm,
        };
        let rec = Recordings {
            psf: psf.map(|a| a.finish()),
            kl_coefficients: n_rec.map(|n| (n, coeffs)),
            frames: frame_rec,
        };
        Ok((result, rec))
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
    /// Parse a TOML configuration (unknown keys are errors naming the key).
    pub fn from_toml_str(text: &str) -> Result<Self, SimError> {
        toml::from_str(text).map_err(|e| SimError::Config {
            key: "(toml)".into(),
            reason: e.to_string(),
        })
    }
}
