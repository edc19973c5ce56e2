//! # tetrad-io
//!
//! Frame and matrix I/O for tetrad: `.npy` ([`npy`]) and FITS ([`fits`]: `.fits`, `.fit`,
//! `.fits.gz`, `.fit.gz`), chosen by the file name's extension (any case) in the functions at
//! the top of this crate: [`read_frames`], [`read_2d`], [`read_any_f64`], [`write_frames_atomic`],
//! [`write_f32_atomic`]. Every write is atomic: a temporary file in the target folder, renamed
//! into place when complete, so a failed or interrupted write leaves the previous file (or none).
//!
//! Both readers parse bytes in memory (`*_from_bytes`), are strict about the format and check
//! every size taken from a header against the bytes actually present before allocating; they are
//! fuzzed in `io/tests/fuzz_readers.rs`.
#![warn(missing_docs)]

pub mod fits;
pub mod npy;

use std::io::Write;
use std::path::{Path, PathBuf};

use ndarray::{Array2, Array3};

pub use fits::FitsError;
pub use npy::NpyError;

/// The extensions the dispatching functions accept, for messages.
pub const ACCEPTED: &str = ".npy, .fits, .fit, .fits.gz, .fit.gz";

/// A stack of frames read from a file.
#[derive(Clone, Debug, PartialEq)]
pub struct Frames {
    /// `[N, H, W]`.
    pub data: Array3<f32>,
    /// Whether the file held a single `[H, W]` frame.
    pub single: bool,
}

/// The file formats, by extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// `.npy`.
    Npy,
    /// `.fits`, `.fit`, or those followed by `.gz`.
    Fits,
}

/// Errors of the dispatching functions.
#[derive(Debug, thiserror::Error)]
pub enum IoError {
    /// A `.npy` error.
    #[error(transparent)]
    Npy(#[from] NpyError),
    /// A FITS error.
    #[error(transparent)]
    Fits(#[from] FitsError),
    /// The file name has none of the accepted extensions.
    #[error("{path}: unknown file type (expected one of {ACCEPTED})", path = path.display())]
    UnknownExtension {
        /// The file.
        path: PathBuf,
    },
}

impl Format {
    /// The format of a path from its extension (any case), or `None`.
    pub fn of(path: &Path) -> Option<Format> {
        let name = path.file_name()?.to_str()?.to_ascii_lowercase();
        let base = name.strip_suffix(".gz");
        if base.is_none() && name.ends_with(".npy") {
            return Some(Format::Npy);
        }
        let base = base.unwrap_or(&name);
        (base.ends_with(".fits") || base.ends_with(".fit")).then_some(Format::Fits)
    }

    /// [`Format::of`], or an error naming the path and the accepted extensions.
    pub fn require(path: &Path) -> Result<Format, IoError> {
        Self::of(path).ok_or_else(|| IoError::UnknownExtension { path: path.into() })
    }
}

/// Read frames: `.npy` `[H, W]` or `[N, H, W]` (f32 or f64), or a FITS 2-D image or 3-D cube.
pub fn read_frames(path: &Path) -> Result<Frames, IoError> {
    Ok(read_frames_with_header(path)?.0)
}

/// [`read_frames`], with the FITS header of the image (`None` for `.npy`), to pass on to
/// [`write_frames_with_header_atomic`].
pub fn read_frames_with_header(path: &Path) -> Result<(Frames, Option<fits::Header>), IoError> {
    Ok(match Format::require(path)? {
        Format::Npy => (npy::read_frames(path)?, None),
        Format::Fits => {
            let (f, h) = fits::read_frames(path)?;
            (f, Some(h))
        }
    })
}

/// Read any numeric array (`.npy`: f32, f64, int8, uint8, bool; FITS: any `BITPIX`) as f64 with
/// its C-order shape.
pub fn read_any_f64(path: &Path) -> Result<(Vec<usize>, Vec<f64>), IoError> {
    Ok(match Format::require(path)? {
        Format::Npy => npy::read_any_f64(path)?,
        Format::Fits => fits::read_any_f64(path)?,
    })
}

/// Read a 2-D array as f64, checking its shape when `expected` is given.
pub fn read_2d(path: &Path, expected: Option<(usize, usize)>) -> Result<Array2<f64>, IoError> {
    Ok(match Format::require(path)? {
        Format::Npy => npy::read_2d(path, expected)?,
        Format::Fits => fits::read_2d(path, expected)?,
    })
}

/// Write f32 frames atomically: `[H, W]` when `single` (and N = 1), else `[N, H, W]`.
pub fn write_frames_atomic(path: &Path, data: &Array3<f32>, single: bool) -> Result<(), IoError> {
    write_frames_with_header_atomic(path, data, single, None)
}

/// [`write_frames_atomic`], copying into a FITS output the cards of `header` that still hold
/// (see [`fits`]); `header` is ignored for `.npy` output.
pub fn write_frames_with_header_atomic(
    path: &Path,
    data: &Array3<f32>,
    single: bool,
    header: Option<&fits::Header>,
) -> Result<(), IoError> {
    match Format::require(path)? {
        Format::Npy => npy::write_frames_atomic(path, data, single)?,
        Format::Fits => fits::write_frames_atomic(path, data, single, header)?,
    }
    Ok(())
}

/// Write an f32 array of any C-order shape atomically (`.npy` or FITS by extension).
pub fn write_f32_atomic(
    path: &Path,
    shape: &[u64],
    values: impl Iterator<Item = f32>,
) -> Result<(), IoError> {
    match Format::require(path)? {
        Format::Npy => npy::write_f32_atomic(path, shape, values)?,
        Format::Fits => fits::write_f32_atomic(path, shape, values, None)?,
    }
    Ok(())
}

/// Write bytes atomically (JSON results, PNG plots).
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let mut tmp = tempfile::NamedTempFile::new_in(parent_dir(path))?;
    tmp.write_all(bytes)?;
    tmp.as_file().sync_all()?;
    tmp.persist(path).map_err(|e| e.error)?;
    Ok(())
}

/// The folder a file is written in (`.` for a bare name).
pub(crate) fn parent_dir(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// The shape frames are written with: `[H, W]` when `single` and N = 1, else `[N, H, W]`.
pub(crate) fn frames_shape(data: &Array3<f32>, single: bool) -> Vec<u64> {
    let (n, h, w) = data.dim();
    if single && n == 1 {
        vec![h as u64, w as u64]
    } else {
        vec![n as u64, h as u64, w as u64]
    }
}

/// `v` as a 2-D array of `shape`, which must be 2-D (and `expected` when given); the error is
/// made by `bad` from the reason.
pub(crate) fn into_2d<E>(
    shape: &[usize],
    v: Vec<f64>,
    expected: Option<(usize, usize)>,
    bad: impl Fn(String) -> E,
) -> Result<ndarray::Array2<f64>, E> {
    if shape.len() != 2 {
        return Err(bad("must be 2-D".into()));
    }
    if let Some(e) = expected
        && (shape[0], shape[1]) != e
    {
        return Err(bad(format!("expected {e:?}")));
    }
    ndarray::Array2::from_shape_vec((shape[0], shape[1]), v).map_err(|e| bad(e.to_string()))
}
