//! # tetrad-sim
//!
//! The single-conjugate AO closed loop of tetrad, for scoring frame processors (denoisers).
//! Laid out by job:
//!
//! - [`config`]: the loop's TOML configuration, its validation ([`ScaoConfig::check`] →
//!   [`CheckedConfig`]); [`presets`]: the built-in presets and the paper's table of modes;
//!   [`error`]: [`SimError`];
//! - [`optics`]: telescope and photometry, atmosphere, the modulated pyramid WFS, the DM and its
//!   KL modes;
//! - [`frames`]: pyramid frames of the paper's system scaled to any detector size (timing a
//!   processor at ELT scale);
//! - [`detector`]: photon and read noise, EMCCD gain and excess noise, dark, background, hot and
//!   dead pixels, ADC (all but photon and read noise off by default);
//! - [`calibration`]: modal basis, valid pixels and reference slopes, interaction matrix,
//!   reconstructor, each a function; [`System`] is a calibrated system;
//! - [`calibration_cache`]: those calibrations on disk, keyed by what they depend on and read
//!   back bit for bit ([`System::new_cached`]);
//! - [`slopes`]: OOPAO's quad-cell slope convention with the zero-flux guard, and the slope
//!   normalisations;
//! - [`processor`]: the [`FrameProcessor`] hook (what a denoiser implements);
//! - [`control`]: the [`control::Controller`] plug point (integrator, per-mode gains, CLOSE) and
//!   OMGI (optimal modal gains from training telemetry);
//! - [`bounds`]: the estimation limits of a frame at an operating point (Fisher information,
//!   Cramér–Rao and Bayesian bounds, the pixel-domain weighted least squares that reaches the
//!   bound);
//! - [`closed_loop`]: the loop state, its one step (the stages in order), the [`Observer`]s
//!   that watch it (telemetry, PSF, frames, KL coefficients, progress; the science metrics are
//!   the built-in one) and the run results.
//!
//! `tetrad-sim` knows nothing of the denoiser: `tetrad-experiments` adapts one into the hook.
//!
//! ```no_run
//! use tetrad_sim::{NoProcessing, ScaoConfig, System, preset};
//! let mut cfg = ScaoConfig::from_toml_str(preset("vlt-paper").unwrap()).unwrap();
//! cfg.run.magnitude = 14.0;
//! cfg.run.iterations = 100;
//! cfg.run.discard = 20;
//! let system = System::new(cfg).unwrap();
//! let result = system.run(&mut NoProcessing, |_| {}).unwrap();
//! println!("SR {:.3}, {:.1} nm RMS", result.sr_marechal_2200nm, result.residual_rms_nm);
//! ```
#![warn(missing_docs)]

pub mod bounds;
pub mod calibration;
pub mod calibration_cache;
pub mod closed_loop;
pub mod config;
pub mod control;
pub mod detector;
pub mod error;
pub mod frames;
pub mod linalg;
pub mod optics;
pub mod presets;
pub mod processor;
pub mod slopes;
mod system;

pub use calibration_cache::{CalibrationCache, CalibrationSource};
pub use closed_loop::{Observer, RecordedFrames, Recordings, RunOptions, RunResult, StepView};
pub use config::{
    CheckedConfig, ControlConfig, ControllerConfig, Measurement, ModalBasisConfig, Normalisation,
    RunConfig, ScaoConfig, ScienceConfig,
};
pub use detector::DetectorConfig;
pub use error::SimError;
pub use presets::{paper_modes, preset};
pub use processor::{
    FrameProcessor, ModalFrames, NoProcessing, Processed, ProcessorError, RunStart,
};
pub use slopes::{SlopeError, SlopeGeometry};
pub use system::System;
