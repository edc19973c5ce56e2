//! The frame hook of the loop: something that processes a detector frame before slopes (a
//! denoiser, a calibration…). The simulator knows no denoiser; `tetrad-experiments` adapts one.
//!
//! A processor is told that a run starts ([`FrameProcessor::begin`]: the magnitude and the
//! controlled modes; a processor with state across frames starts a new series there) and is
//! then given each detector frame once ([`FrameProcessor::process`]). It changes the frame in
//! place ([`Processed::InPlace`]: one estimate for every mode) or returns several estimates with
//! the estimate each controlled mode is measured on ([`Processed::Modal`], a per-mode α scheme).

use ndarray::ArrayViewMut2;

/// Several estimates of one frame and, for every controlled mode, the estimate its modal
/// measurement is taken from (a per-mode α scheme: [`Processed::Modal`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ModalFrames {
    /// The estimates.
    pub frames: Vec<ndarray::Array2<f32>>,
    /// For each controlled mode, the index of its estimate in `frames`, or `None` for the frame
    /// as the processor left it (the noisy frame, for a processor that does not change it).
    pub mode_source: Vec<Option<usize>>,
}

/// What [`FrameProcessor::process`] made of a frame.
#[derive(Clone, Debug, PartialEq)]
pub enum Processed {
    /// The frame was processed in place: its slopes give every mode.
    InPlace,
    /// Several estimates with the mode → estimate map (`n_modes` entries); the loop computes
    /// slopes and the modal measurement for each estimate and takes mode k from its own.
    Modal(ModalFrames),
}

/// The run a processor is about to see ([`FrameProcessor::begin`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RunStart {
    /// Guide-star magnitude of the run (for α tables by magnitude).
    pub magnitude: f64,
    /// Modes the loop controls (the length of a [`ModalFrames::mode_source`]).
    pub n_modes: usize,
}

/// A frame processor's failure, in its own words (the loop adds the processor's name and the
/// step: [`crate::SimError::Processor`]).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct ProcessorError(pub String);

impl From<String> for ProcessorError {
    fn from(s: String) -> Self {
        ProcessorError(s)
    }
}

/// Something that processes a detector frame before slopes (a denoiser, a calibration…).
pub trait FrameProcessor: Send {
    /// Name for results and errors.
    fn name(&self) -> String;
    /// A run starts (default: nothing). A processor that keeps state across frames (a time
    /// series, a pilot) starts afresh here.
    fn begin(&mut self, run: &RunStart) -> Result<(), ProcessorError> {
        let _ = run;
        Ok(())
    }
    /// Process one frame (electrons, `[row, col]`): in place, or as several estimates.
    fn process(&mut self, frame: ArrayViewMut2<'_, f32>) -> Result<Processed, ProcessorError>;
}

/// The identity processor (the noisy loop).
#[derive(Debug, Default, Clone, Copy)]
pub struct NoProcessing;

impl FrameProcessor for NoProcessing {
    fn name(&self) -> String {
        "none".into()
    }
    fn process(&mut self, _frame: ArrayViewMut2<'_, f32>) -> Result<Processed, ProcessorError> {
        Ok(Processed::InPlace)
    }
}
