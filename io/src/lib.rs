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

/// Write bytes atomically (JSON results, PNG plots) with [`AtomicFile`].
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let mut f = AtomicFile::create(path)?;
    f.file().write_all(bytes)?;
    f.commit()
}

/// A file written under a temporary name (`.tmp-NAME-PID-N`) in its target folder and renamed
/// onto its path by [`AtomicFile::commit`], so that readers see the previous file or the complete
/// new one, never a part; dropped uncommitted (an error on the way), the temporary file is
/// removed. It is created as any new file is (on Unix mode 0666 less the process's umask: 0644
/// with the usual umask 022), so results in a shared folder are readable by the group as the
/// user's other files are.
#[derive(Debug)]
pub struct AtomicFile {
    file: Option<std::fs::File>,
    tmp: PathBuf,
    path: PathBuf,
}

impl AtomicFile {
    /// Create the temporary file for `path`. A missing folder is an error that names it (not
    /// the temporary name).
    pub fn create(path: &Path) -> std::io::Result<AtomicFile> {
        use std::sync::atomic::{AtomicU64, Ordering};
        static COUNTER: AtomicU64 = AtomicU64::new(0);
        let dir = parent_dir(path);
        if !dir.is_dir() {
            return Err(std::io::Error::new(
                std::io::ErrorKind::NotFound,
                format!("the folder {} does not exist", dir.display()),
            ));
        }
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        loop {
            let n = COUNTER.fetch_add(1, Ordering::Relaxed);
            let tmp = dir.join(format!(".tmp-{name}-{}-{n}", std::process::id()));
            match std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&tmp)
            {
                Ok(file) => {
                    return Ok(AtomicFile {
                        file: Some(file),
                        tmp,
                        path: path.to_path_buf(),
                    });
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
                Err(e) => return Err(e),
            }
        }
    }

    /// The open temporary file, to write into.
    pub fn file(&mut self) -> &mut std::fs::File {
        self.file
            .as_mut()
            .expect("an uncommitted AtomicFile holds its file")
    }

    /// Flush the data to disk and rename the temporary file onto the target path.
    pub fn commit(mut self) -> std::io::Result<()> {
        let file = self
            .file
            .take()
            .expect("an uncommitted AtomicFile holds its file");
        file.sync_all()?;
        drop(file);
        std::fs::rename(&self.tmp, &self.path)?;
        // committed: nothing for Drop to remove
        self.tmp = PathBuf::new();
        Ok(())
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if !self.tmp.as_os_str().is_empty() {
            self.file = None;
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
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

/// FNV-1a, 64 bit: the hash that names runs (`tetrad_lab`) and calibration keys
/// (`tetrad_sim::calibration_cache`). Not cryptographic: it tells inputs apart, it does not
/// defend against crafted ones.
pub fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The published FNV-1a 64-bit test vectors (Fowler, Noll, Vo: the reference
    /// implementation's test suite).
    #[test]
    fn fnv1a_matches_the_reference_vectors() {
        assert_eq!(fnv1a(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a(b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a(b"foobar"), 0x8594_4171_f739_67e8);
    }

    /// Atomic writes create files as `std::fs::write` does (the umask applies: no 0600), leave
    /// no temporary file, replace the previous file, and a missing folder is an error naming
    /// the folder, not a temporary name.
    #[test]
    fn atomic_files_have_the_usual_mode_and_clear_errors() {
        let dir = tempfile::tempdir().unwrap();
        let plain = dir.path().join("plain.json");
        std::fs::write(&plain, b"x").unwrap();
        let atomic = dir.path().join("atomic.json");
        write_bytes_atomic(&atomic, b"first").unwrap();
        write_bytes_atomic(&atomic, b"second").unwrap();
        assert_eq!(std::fs::read(&atomic).unwrap(), b"second");
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
            assert_eq!(mode(&atomic), mode(&plain));
            let npy = dir.path().join("a.npy");
            npy::write_f32_atomic(&npy, &[2], [1.0f32, 2.0].into_iter()).unwrap();
            assert_eq!(mode(&npy), mode(&plain));
        }
        let names: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert!(names.iter().all(|n| !n.starts_with(".tmp")), "{names:?}");
        {
            // dropped uncommitted: nothing left
            let mut f = AtomicFile::create(&dir.path().join("never.json")).unwrap();
            f.file().write_all(b"partial").unwrap();
        }
        assert!(!dir.path().join("never.json").exists());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 3);
        let missing = dir.path().join("no-such-folder/out.json");
        let err = write_bytes_atomic(&missing, b"x").unwrap_err().to_string();
        assert!(
            err.contains("no-such-folder") && err.contains("does not exist"),
            "{err}"
        );
        assert!(!err.contains("no-such-folder/.tmp"), "{err}");
    }
}
