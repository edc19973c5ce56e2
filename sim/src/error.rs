//! The simulator's error type.

use std::path::PathBuf;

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
    #[error("frame processor '{name}' at step {step}: {source}")]
    Processor {
        /// Processor name.
        name: String,
        /// Loop step.
        step: usize,
        /// What it said.
        source: crate::processor::ProcessorError,
    },
}
