//! The SCAO closed loop: atmosphere → pupil − DM → modulated PyWFS → detector → frame processor
//! → slopes (normalised by the frame's, a running-mean or the calibrated flux) → modal
//! reconstructor → controller ([`crate::control::Controller`]: integrator by default) → DM
//! (two-frame delay); science residual and Strehl.
//!
//! A run is a [`LoopState`] stepped [`LoopState::step`] by step: each step runs the stages of
//! [`stages`] in order and then shows a read-only [`StepView`] to the run's [`Observer`]s. The
//! science metrics of [`RunResult`] are the built-in observer ([`recorders::Science`]);
//! telemetry, the PSF, frames, KL coefficients and progress are observers the caller attaches
//! ([`RunOptions`] builds the usual ones; [`System::run_observed`] takes any).
//!
//! Timing convention (two-frame delay): the frame read at step t is reconstructed at the end of
//! step t; the new command reaches the DM at the start of step t + 2 (one frame of integration,
//! one of computation), so the DM seen at step t carries the measurements up to step t − 2.
//!
//! Strehl: `sr_marechal_2200nm = exp(−(2π·RMS/2.2 µm)²)` with RMS the root mean square over the
//! recorded steps of the piston-removed residual RMS (the paper's convention), and
//! `sr_long_exposure_k`, the on-axis value of the long-exposure K-band PSF over the diffraction
//! limit (mean over steps of |⟨A·exp(iφ)⟩|² / ⟨A⟩²).

pub mod observer;
pub mod recorders;
pub mod stages;
mod state;

use serde::{Deserialize, Serialize};

pub use observer::{Needs, Observer, RunContext, StepView};
pub use recorders::{
    FrameRecorder, KlRecorder, PsfRecorder, RecordedFrames, Science, TelemetryRecorder,
};
pub use state::{LoopState, StepOutcome};

use crate::System;
use crate::control::{Controller, ModalTelemetry};
use crate::error::SimError;
use crate::processor::{FrameProcessor, RunStart};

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

/// Optional recordings of a run (each one a built-in observer of [`recorders`]).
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

/// Coefficient of a field on a mode (mean over the pupil pixels of field × mode; the modes have
/// 1 m RMS, so this is the mode's amplitude in m RMS for orthonormal modes).
pub fn project(field: &[f64], mode: &[f64], pupil_px: &[usize]) -> f64 {
    pupil_px.iter().map(|&p| field[p] * mode[p]).sum::<f64>() / pupil_px.len() as f64
}

impl System {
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

    /// The loop with any controller and the recordings of `options` (built-in observers) and a
    /// progress callback (called with each step index).
    pub fn run_controlled(
        &self,
        processor: &mut dyn FrameProcessor,
        controller: &mut dyn Controller,
        options: &RunOptions,
        mut progress: impl FnMut(usize),
    ) -> Result<(RunResult, Recordings), SimError> {
        self.run_recorded(processor, controller, options, &mut [&mut progress])
    }

    /// The loop with any controller, the recordings of `options` (built-in observers) and the
    /// caller's own observers (after the recorders, in order).
    pub fn run_recorded(
        &self,
        processor: &mut dyn FrameProcessor,
        controller: &mut dyn Controller,
        options: &RunOptions,
        extra: &mut [&mut dyn Observer],
    ) -> Result<(RunResult, Recordings), SimError> {
        let mut psf = options.psf_padding.map(PsfRecorder::new);
        let mut kl = options.kl_coefficients.map(KlRecorder::new);
        let mut frames = options.frame_stride.map(FrameRecorder::new);
        let mut telemetry = options.telemetry.then(TelemetryRecorder::default);
        let mut observers: Vec<&mut dyn Observer> = Vec::new();
        if let Some(o) = kl.as_mut() {
            observers.push(o);
        }
        if let Some(o) = psf.as_mut() {
            observers.push(o);
        }
        if let Some(o) = frames.as_mut() {
            observers.push(o);
        }
        if let Some(o) = telemetry.as_mut() {
            observers.push(o);
        }
        for o in extra.iter_mut() {
            observers.push(&mut **o);
        }
        let result = self.run_observed(processor, controller, &mut observers)?;
        drop(observers);
        let rec = Recordings {
            psf: psf.and_then(PsfRecorder::finish),
            kl_coefficients: kl.map(|k| (k.n_modes(), k.coefficients)),
            frames: frames.map(|f| f.frames),
            telemetry: telemetry.map(|t| t.telemetry),
        };
        Ok((result, rec))
    }

    /// The loop with any controller and any observers (owned by the caller, read after the
    /// run): the controller is reset, the processor begun ([`FrameProcessor::begin`]), each
    /// observer begun,
    /// and the loop stepped until `run.iterations` or a divergence. The science metrics of the
    /// result come from the built-in [`Science`] observer.
    pub fn run_observed(
        &self,
        processor: &mut dyn FrameProcessor,
        controller: &mut dyn Controller,
        observers: &mut [&mut dyn Observer],
    ) -> Result<RunResult, SimError> {
        let cfg = &self.config;
        let mut state = LoopState::new(self)?;
        let nm = self.n_modes;
        controller.reset(nm).map_err(|e| SimError::Config {
            key: "control.controller".into(),
            reason: e.to_string(),
        })?;
        if let Some(d) = controller.delay().filter(|&d| d != cfg.control.delay) {
            return Err(SimError::Config {
                key: "control.controller.delay".into(),
                reason: format!(
                    "{} was made for a delay of {d} frames, the loop's control.delay is {}",
                    controller.name(),
                    cfg.control.delay
                ),
            });
        }
        let start = RunStart {
            magnitude: cfg.run.magnitude,
            n_modes: nm,
        };
        processor
            .begin(&start)
            .map_err(|source| SimError::Processor {
                name: processor.name(),
                step: 0,
                source,
            })?;
        let mut science = Science::default();
        let mut needs = Needs::default();
        {
            let ctx = state.context();
            science.begin(&ctx)?;
            for o in observers.iter_mut() {
                o.begin(&ctx)?;
                needs = needs.union(o.needs());
            }
        }
        state.set_needs(needs);
        let mut all: Vec<&mut dyn Observer> = Vec::with_capacity(observers.len() + 1);
        all.push(&mut science);
        for o in observers.iter_mut() {
            all.push(&mut **o);
        }
        let mut times = Vec::with_capacity(cfg.run.iterations);
        let mut diverged_step = None;
        for _ in 0..cfg.run.iterations {
            let t0 = std::time::Instant::now();
            let step = state.step_index();
            match state.step(processor, controller, &mut all)? {
                StepOutcome::Continue => times.push(t0.elapsed().as_secs_f64() * 1e3),
                StepOutcome::Diverged => {
                    diverged_step = Some(step);
                    break;
                }
            }
        }
        drop(all);
        let photons = state.photons();
        let diverged = diverged_step.is_some();
        let rms_steps = science.rms_steps;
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
        let sr_long_exposure_k = if diverged {
            0.0
        } else {
            science.long_exposure_sum / recorded.len().max(1) as f64
        };
        times.sort_by(f64::total_cmp);
        Ok(RunResult {
            processor: processor.name(),
            sr_marechal_2200nm: sr,
            sr_long_exposure_k,
            residual_rms_nm: rms,
            residual_rms_nm_per_step: rms_steps,
            ms_per_iteration_median: times.get(times.len() / 2).copied().unwrap_or(0.0),
            photons_per_frame_mean: photons,
            modes: nm,
            controller: controller.name(),
            final_gains: controller.gains(),
            diverged,
            diverged_step,
        })
    }
}
