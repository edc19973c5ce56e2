use tetrad_bases::BasisError;
use tetrad_noise::NoiseError;

/// Errors of the denoiser.
#[derive(Debug, thiserror::Error)]
pub enum DenoiseError {
    /// A pixel is NaN or infinite.
    #[error("pixel (row {row}, col {col}) is not finite ({value})")]
    NonFinite {
        /// Row of the pixel.
        row: usize,
        /// Column of the pixel.
        col: usize,
        /// Its value.
        value: f32,
    },
    /// The frame is smaller than one block.
    #[error("frame of {rows}x{cols} pixels is smaller than one {block}x{block} block")]
    FrameTooSmall {
        /// Frame rows.
        rows: usize,
        /// Frame columns.
        cols: usize,
        /// Block size.
        block: usize,
    },
    /// A configuration value is out of range.
    #[error("config key '{key}': {reason}")]
    Parameter {
        /// The key.
        key: String,
        /// What is wrong.
        reason: String,
    },
    /// The configuration text could not be parsed (unknown key, wrong type, …).
    #[error("config: {0}")]
    Config(String),
    /// The bad-pixel map does not have the frame's shape.
    #[error("bad-pixel map is {}x{} but the frame is {}x{}", map.0, map.1, frame.0, frame.1)]
    BadPixelShape {
        /// (rows, cols) of the map.
        map: (usize, usize),
        /// (rows, cols) of the frame.
        frame: (usize, usize),
    },
    /// The output buffer of [`crate::Denoiser::denoise_into`] does not have the frame's shape.
    #[error("output is {}x{} but the frame is {}x{}", out.0, out.1, frame.0, frame.1)]
    OutputShape {
        /// (rows, cols) of the output.
        out: (usize, usize),
        /// (rows, cols) of the frame.
        frame: (usize, usize),
    },
    /// From the basis.
    #[error(transparent)]
    Basis(#[from] BasisError),
    /// From the noise estimator.
    #[error(transparent)]
    Noise(#[from] NoiseError),
}
