//! Observers: what watches the loop without being part of it.
//!
//! An [`Observer`] says what it needs ([`Observer::needs`]), is told the run is starting
//! ([`Observer::begin`], with the calibrated system and the run's constants), and is shown a
//! read-only view of every step that completed its stages ([`Observer::observe`]). It cannot
//! change the loop: the same seeds give the same bits with any set of observers. The caller owns
//! its observers and reads them after the run; the recordings of [`crate::RunOptions`]
//! (telemetry, PSF, frames, KL coefficients) and the progress callback are observers of
//! [`super::recorders`], and the science metrics of [`crate::RunResult`] are the built-in one.

use ndarray::Array2;

use crate::System;
use crate::error::SimError;

/// What an observer needs the loop to keep for it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Needs {
    /// The detector frame as read, before the frame processor changes it (one copy of the frame
    /// per step; [`StepView::raw_frame`]).
    pub raw_frame: bool,
}

impl Needs {
    /// Both needs together.
    pub fn union(self, other: Needs) -> Needs {
        Needs {
            raw_frame: self.raw_frame || other.raw_frame,
        }
    }
}

/// The constants of a run, given to [`Observer::begin`].
pub struct RunContext<'a> {
    /// The calibrated system (configuration, optics, modal basis, calibration).
    pub system: &'a System,
    /// Indices of the pupil pixels on the `resolution²` phase grid.
    pub pupil_pixels: &'a [usize],
    /// Photons per frame (noise-free expectation).
    pub photons: f64,
    /// Controlled modes.
    pub n_modes: usize,
}

/// A read-only view of one loop step, after its stages ran (residual, science, frame,
/// processor, slopes, measurement, controller) and before its command enters the delay line.
pub struct StepView<'a> {
    /// Step index (from 0).
    pub step: usize,
    /// The step counts in the statistics (`step ≥ run.discard`).
    pub recorded: bool,
    /// Atmospheric OPD at the telescope (m, `resolution²` row-major).
    pub atmosphere: &'a [f64],
    /// DM OPD of the commands applied at this step (m).
    pub dm: &'a [f64],
    /// Residual OPD, atmosphere − DM (m).
    pub residual: &'a [f64],
    /// Mean of the residual over the pupil (the piston the science metrics remove, m).
    pub piston: f64,
    /// Piston-removed residual RMS over the pupil (nm).
    pub residual_rms_nm: f64,
    /// Noise-free expected detector frame (e-, `side²` row-major).
    pub expected_frame: &'a [f64],
    /// The frame as the detector read it, before the frame processor; only when an observer
    /// [`Needs::raw_frame`].
    pub raw_frame: Option<&'a Array2<f32>>,
    /// The frame as the frame processor left it.
    pub frame: &'a Array2<f32>,
    /// Modal measurement of the controlled modes (m RMS).
    pub measurement: &'a [f64],
    /// The controller's command increment of the controlled modes, before `factor`.
    pub increment: &'a [f64],
    /// The factor the controller applied to the increment.
    pub factor: f64,
    /// The new DM commands (they reach the DM after the loop delay).
    pub commands: &'a [f64],
}

/// Something that watches the loop's steps (a recorder, a progress bar, a diagnostic).
pub trait Observer {
    /// What the loop must keep for it (default: nothing beyond the step view).
    fn needs(&self) -> Needs {
        Needs::default()
    }
    /// The run starts (default: nothing). An error stops the run before its first step.
    fn begin(&mut self, run: &RunContext<'_>) -> Result<(), SimError> {
        let _ = run;
        Ok(())
    }
    /// One step completed its stages.
    fn observe(&mut self, step: &StepView<'_>);
}

impl<F: FnMut(usize)> Observer for F {
    /// A closure is a progress observer: it is called with each step index.
    fn observe(&mut self, step: &StepView<'_>) {
        self(step.step)
    }
}
