//! The loop's configuration: the TOML of a preset (every section and key), its defaults, and
//! its validation. [`ScaoConfig::check`] returns a [`CheckedConfig`], the only thing a
//! [`crate::System`] is calibrated from; parsing alone ([`ScaoConfig::from_toml_str`]) checks
//! only the structure.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::control::Controller;
use crate::detector::DetectorConfig;
use crate::error::SimError;
use crate::optics::atmosphere::AtmosphereConfig;
use crate::optics::dm::DmConfig;
use crate::optics::pyramid::PyramidConfig;
use crate::optics::telescope::{Photometry, TelescopeConfig};
pub use crate::slopes::Normalisation;

/// Where the modal basis comes from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case", tag = "kind")]
pub enum ModalBasisConfig {
    /// Karhunen–Loève modes of the DM from von Kármán statistics (see [`crate::optics::kl`]).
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
    /// loop as diverged and ends the run (see [`crate::RunResult::diverged`]).
    #[serde(default = "default_divergence_nm")]
    pub divergence_nm: f64,
    /// How the modal measurement is made from the (processed) frame: `slopes` (the slopes and
    /// the least-squares reconstructor; the default) or `pixel-wls` (the pixel-domain weighted
    /// least squares about the flat-wavefront operating point, the flux a nuisance:
    /// [`crate::bounds::PixelWls`]). Left out of the config's text at its default, so configs
    /// and run names from before the key are unchanged.
    #[serde(default, skip_serializing_if = "Measurement::is_slopes")]
    pub measurement: Measurement,
}

/// How the loop measures the modes ([`ControlConfig::measurement`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Measurement {
    /// Slopes (quad-cell, the loop's normalisation) and the least-squares reconstructor.
    #[default]
    Slopes,
    /// The pixel-domain weighted least squares about the flat-wavefront operating point.
    PixelWls,
}

impl Measurement {
    /// The default.
    pub fn is_slopes(&self) -> bool {
        *self == Measurement::Slopes
    }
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
    /// Pseudo-open-loop control with the modal MMSE reconstructor and leaky gains
    /// ([`crate::control::predictive`]).
    Polc(crate::control::PolcConfig),
    /// Per-mode Kalman filter on AR(2) disturbance models ([`crate::control::predictive`]).
    Kalman(crate::control::KalmanConfig),
    /// Per-mode linear predictor of the pseudo-open-loop disturbance
    /// ([`crate::control::predictive`]).
    Predictor(crate::control::PredictorConfig),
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
            ControllerConfig::Polc(c) => {
                Box::new(crate::control::Predictive::polc(c).map_err(ctl)?)
            }
            ControllerConfig::Kalman(c) => {
                Box::new(crate::control::Predictive::kalman(c).map_err(ctl)?)
            }
            ControllerConfig::Predictor(c) => {
                Box::new(crate::control::Predictive::predictor(c).map_err(ctl)?)
            }
        })
    }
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

impl ScaoConfig {
    /// Check the configuration without building anything: the checks [`crate::System::new`] makes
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
        let obstruction = self.telescope.obstruction;
        if !(obstruction.is_finite() && (0.0..1.0).contains(&obstruction)) {
            return bad(
                "telescope.obstruction",
                format!("must be in [0, 1) (a fraction of the diameter), got {obstruction}"),
            );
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
        if let Err((key, reason)) = self.atmosphere.check_boiling() {
            return bad(&key, reason);
        }
        if let Err((key, reason)) = self.atmosphere.check_repeat(
            self.telescope.diameter,
            self.telescope.pixel(),
            self.run.iterations,
            self.telescope.frequency,
        ) {
            return bad(&key, reason);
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

    /// Validate and wrap: the configuration a [`crate::System`] is built from.
    pub fn check(self) -> Result<CheckedConfig, SimError> {
        self.validate()?;
        Ok(CheckedConfig(self))
    }

    /// Parse a TOML configuration (unknown keys are errors naming the key).
    pub fn from_toml_str(text: &str) -> Result<Self, SimError> {
        toml::from_str(text).map_err(|e| SimError::Config {
            key: "(toml)".into(),
            reason: e.to_string(),
        })
    }
}

/// A configuration that passed [`ScaoConfig::validate`] (made by [`ScaoConfig::check`]).
#[derive(Clone, Debug, PartialEq)]
pub struct CheckedConfig(ScaoConfig);

impl CheckedConfig {
    /// The configuration.
    pub fn into_inner(self) -> ScaoConfig {
        self.0
    }
}

impl std::ops::Deref for CheckedConfig {
    type Target = ScaoConfig;
    fn deref(&self) -> &ScaoConfig {
        &self.0
    }
}
