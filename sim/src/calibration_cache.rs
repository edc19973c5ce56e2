//! The calibration cache: the modal basis, the slope geometry (valid pixels and reference
//! slopes), the flat frame's flux and the interaction matrix of a configuration, kept on disk
//! under a key of everything they depend on, so that the runs of a sweep (and its shards, with
//! the folder on shared storage) calibrate once.
//!
//! **Key.** The telescope (all but its frame rate), the pyramid, the DM, the wavelength, the
//! outer scale L0 (the KL modes' statistics), the modal basis (for a file: its path and a hash
//! of its bytes), `control.push_pull`, `control.valid_modulation`, `control.valid_light_ratio`,
//! the cache's format and the code version the caller names ([`CalibrationCache::new`]).
//! Nothing else of the configuration enters a calibration: the magnitude, the atmosphere's
//! seeds and r0, the detector, the controller and the gains change the run, not the calibration.
//! The number of controlled modes is not in the key either: the interaction matrix's columns
//! are independent of one another ([`crate::calibration::interaction_columns`]), so a stored
//! matrix serves any number of modes up to its own, and a request for more computes only the
//! missing columns and stores the wider matrix.
//!
//! **Bits.** What comes back is bit-identical to a fresh calibration (f64 stored as their
//! bytes). The reconstructor's Cholesky factor of the normal matrix is kept too, for the most
//! modes calibrated so far: the factor is computed row by row, so that of fewer modes is its
//! leading block and that of more modes continues it
//! ([`crate::linalg::LeastSquares::new_from`]) — bit-identical, and at ELT scale minutes less
//! per run. A file that does not read back whole — truncated, another format, a checksum
//! that does not match, a key that differs from the one asked for (a hash collision) — is a
//! miss: the calibration runs and replaces it. Files are written atomically, so concurrent runs
//! that calibrate the same key leave one complete file.
//!
//! **File.** `DIR/calibration-<hash>.bin`: a magic line (`v2`; `v1` files, without the
//! factor, are still read), the key's TOML, the arrays as little-endian u64 lengths and f64
//! values, and an FNV-1a checksum of all before it.

use std::path::{Path, PathBuf};

use serde::Serialize;
use tetrad_io::fnv1a;

use crate::calibration::ModalBasis;
use crate::config::{CheckedConfig, ModalBasisConfig};
use crate::error::SimError;
use crate::linalg::Cholesky;
use crate::optics::dm::DmConfig;
use crate::optics::pyramid::PyramidConfig;
use crate::optics::telescope::TelescopeConfig;
use crate::slopes::SlopeGeometry;

const MAGIC: &[u8] = b"tetrad calibration v2\n";
/// The first format: the same without the reconstructor's factor (still read).
const MAGIC_V1: &[u8] = b"tetrad calibration v1\n";

/// A folder of stored calibrations (see the [module](self)).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CalibrationCache {
    dir: PathBuf,
    code: String,
}

/// Where a system's calibration came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum CalibrationSource {
    /// Computed, no cache.
    #[default]
    Fresh,
    /// Computed and stored (the cache had no usable file for the key).
    Stored,
    /// Read from the cache.
    Cached,
    /// Read from the cache, with interaction-matrix columns from `from` on computed and the
    /// wider matrix stored.
    Extended {
        /// The columns the file had.
        from: usize,
    },
}

impl std::fmt::Display for CalibrationSource {
    /// `fresh`, `stored`, `cached` or `extended from N` (the words of a sweep's `timings.csv`).
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CalibrationSource::Fresh => f.write_str("fresh"),
            CalibrationSource::Stored => f.write_str("stored"),
            CalibrationSource::Cached => f.write_str("cached"),
            CalibrationSource::Extended { from } => write!(f, "extended from {from}"),
        }
    }
}

/// The calibration that the cache keeps.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Stored {
    pub basis: ModalBasis,
    pub geometry: SlopeGeometry,
    pub flat_norm_per_photon: f64,
    /// Interaction-matrix columns (slopes of one mode each), modes 0..len.
    pub columns: Vec<Vec<f64>>,
    /// The Cholesky factor of the normal matrix of the first columns (any number up to all):
    /// the reconstructor of any number of modes starts from it
    /// ([`crate::linalg::LeastSquares::new_from`]).
    pub factor: Option<Cholesky>,
}

#[derive(Serialize)]
struct Key<'a> {
    format: &'static str,
    code: &'a str,
    telescope: TelescopeConfig,
    pyramid: &'a PyramidConfig,
    dm: &'a DmConfig,
    wavelength: f64,
    modal_basis: BasisKey,
    push_pull: f64,
    valid_modulation: f64,
    valid_light_ratio: f64,
}

#[derive(Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
enum BasisKey {
    Kl {
        l0: f64,
    },
    File {
        path: PathBuf,
        bytes: u64,
        fnv1a: String,
    },
}

impl CalibrationCache {
    /// A cache in `dir` (created when first written) for the code named `code` (e.g. its
    /// version and commit): calibrations stored by other code are not used, since a change of
    /// the optics' code changes the calibration.
    pub fn new(dir: impl Into<PathBuf>, code: impl Into<String>) -> Self {
        CalibrationCache {
            dir: dir.into(),
            code: code.into(),
        }
    }

    /// The folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The key of a configuration's calibration (TOML) and the file it is stored in. Reads the
    /// modal basis file, when there is one, to hash it.
    pub fn key_of(&self, config: &CheckedConfig) -> Result<(String, PathBuf), SimError> {
        let modal_basis = match &config.control.modal_basis {
            ModalBasisConfig::Kl => BasisKey::Kl {
                l0: config.atmosphere.l0,
            },
            ModalBasisConfig::File { path } => {
                let bytes = std::fs::read(path).map_err(|e| SimError::File {
                    path: path.clone(),
                    reason: e.to_string(),
                })?;
                BasisKey::File {
                    path: path.clone(),
                    bytes: bytes.len() as u64,
                    fnv1a: format!("{:016x}", fnv1a(&bytes)),
                }
            }
        };
        let key = Key {
            format: "1",
            code: &self.code,
            telescope: TelescopeConfig {
                frequency: 0.0,
                ..config.telescope.clone()
            },
            pyramid: &config.pyramid,
            dm: &config.dm,
            wavelength: config.photometry.wavelength,
            modal_basis,
            push_pull: config.control.push_pull,
            valid_modulation: config.control.valid_modulation,
            valid_light_ratio: config.control.valid_light_ratio,
        };
        let text = toml::to_string(&key).map_err(|e| SimError::Calibration(e.to_string()))?;
        let path = self
            .dir
            .join(format!("calibration-{:016x}.bin", fnv1a(text.as_bytes())));
        Ok((text, path))
    }

    /// The stored calibration of `key` in `path`, if it reads back whole.
    pub(crate) fn load(&self, key: &str, path: &Path) -> Option<Stored> {
        let bytes = std::fs::read(path).ok()?;
        decode(&bytes, key)
    }

    /// Store a calibration under `key` in `path` (atomically).
    pub(crate) fn store(&self, key: &str, path: &Path, stored: &Stored) -> Result<(), SimError> {
        let err = |e: std::io::Error| SimError::File {
            path: path.to_path_buf(),
            reason: format!("writing the calibration cache: {e}"),
        };
        std::fs::create_dir_all(&self.dir).map_err(|e| SimError::File {
            path: self.dir.clone(),
            reason: format!("creating the calibration cache: {e}"),
        })?;
        tetrad_io::write_bytes_atomic(path, &encode(key, stored)).map_err(err)
    }
}

fn encode(key: &str, s: &Stored) -> Vec<u8> {
    let mut out = Vec::new();
    let u = |out: &mut Vec<u8>, v: usize| out.extend_from_slice(&(v as u64).to_le_bytes());
    let f = |out: &mut Vec<u8>, v: &[f64]| {
        u(out, v.len());
        for x in v {
            out.extend_from_slice(&x.to_le_bytes());
        }
    };
    out.extend_from_slice(MAGIC);
    u(&mut out, key.len());
    out.extend_from_slice(key.as_bytes());
    u(&mut out, s.basis.n_available);
    f(&mut out, &s.basis.m2c);
    let g = &s.geometry;
    for v in [
        g.frame_shape.0,
        g.frame_shape.1,
        g.pupil,
        g.starts.0,
        g.starts.1,
    ] {
        u(&mut out, v);
    }
    out.extend(g.valid.iter().map(|&b| u8::from(b)));
    f(&mut out, &g.reference);
    f(&mut out, &[s.flat_norm_per_photon]);
    u(&mut out, s.columns.len());
    for c in &s.columns {
        f(&mut out, c);
    }
    u(&mut out, s.factor.as_ref().map_or(0, Cholesky::n));
    f(
        &mut out,
        &s.factor.as_ref().map_or(vec![], Cholesky::packed_lower),
    );
    let sum = fnv1a(&out);
    out.extend_from_slice(&sum.to_le_bytes());
    out
}

/// A reader of the encoded bytes that fails (None) rather than read past the end.
struct Reader<'a> {
    b: &'a [u8],
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        (n <= self.b.len()).then(|| {
            let (head, tail) = self.b.split_at(n);
            self.b = tail;
            head
        })
    }
    fn u(&mut self) -> Option<usize> {
        let v = u64::from_le_bytes(self.take(8)?.try_into().ok()?);
        usize::try_from(v).ok()
    }
    fn f(&mut self) -> Option<Vec<f64>> {
        let n = self.u()?;
        let bytes = self.take(n.checked_mul(8)?)?;
        Some(
            bytes
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
                .collect(),
        )
    }
}

fn decode(bytes: &[u8], key: &str) -> Option<Stored> {
    let body_len = bytes.len().checked_sub(8)?;
    let (body, sum) = bytes.split_at(body_len);
    if fnv1a(body).to_le_bytes() != sum {
        return None;
    }
    let mut r = Reader { b: body };
    let v1 = match r.take(MAGIC.len())? {
        m if m == MAGIC => false,
        m if m == MAGIC_V1 => true,
        _ => return None,
    };
    let key_len = r.u()?;
    if r.take(key_len)? != key.as_bytes() {
        return None;
    }
    let n_available = r.u()?;
    let m2c = r.f()?;
    if n_available == 0 || m2c.len() % n_available != 0 {
        return None;
    }
    let (fh, fw, pupil, a, b) = (r.u()?, r.u()?, r.u()?, r.u()?, r.u()?);
    let valid = r.take(pupil.checked_mul(pupil)?)?;
    let valid =
        ndarray::Array2::from_shape_vec((pupil, pupil), valid.iter().map(|&v| v != 0).collect())
            .ok()?;
    let reference = r.f()?;
    let flat = r.f()?;
    let n_columns = r.u()?;
    let mut columns = Vec::with_capacity(n_columns.min(body.len() / 8));
    for _ in 0..n_columns {
        let c = r.f()?;
        if c.len() != reference.len() {
            return None;
        }
        columns.push(c);
    }
    let (n_factor, packed) = if v1 { (0, vec![]) } else { (r.u()?, r.f()?) };
    let factor = match n_factor {
        0 if packed.is_empty() => None,
        n if n > 0 && n <= columns.len() => Some(Cholesky::from_packed_lower(&packed, n)?),
        _ => return None,
    };
    if !r.b.is_empty()
        || flat.len() != 1
        || valid.iter().filter(|v| **v).count() * 2 != reference.len()
    {
        return None;
    }
    Some(Stored {
        basis: ModalBasis { m2c, n_available },
        geometry: SlopeGeometry {
            frame_shape: (fh, fw),
            pupil,
            starts: (a, b),
            valid,
            reference,
        },
        flat_norm_per_photon: flat[0],
        columns,
        factor,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stored() -> Stored {
        let mut valid = ndarray::Array2::from_elem((3, 3), false);
        valid[[1, 1]] = true;
        valid[[0, 2]] = true;
        Stored {
            basis: ModalBasis {
                m2c: vec![1.0, -0.0, f64::MIN_POSITIVE, 3.5, 1e300, -2.25],
                n_available: 2,
            },
            geometry: SlopeGeometry {
                frame_shape: (8, 8),
                pupil: 3,
                starts: (1, 5),
                valid,
                reference: vec![0.1, 0.2, 0.3, 0.4],
            },
            flat_norm_per_photon: 0.125,
            columns: vec![vec![1.0, 2.0, 3.0, 4.0], vec![5.0, 6.0, 7.0, f64::EPSILON]],
            factor: Cholesky::from_packed_lower(&[2.0, 0.5, 3.0], 2),
        }
    }

    #[test]
    fn a_stored_calibration_reads_back_bit_for_bit_and_a_damaged_one_not_at_all() {
        let s = stored();
        let bytes = encode("key", &s);
        let back = decode(&bytes, "key").expect("reads back");
        assert_eq!(back, s);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&back.basis.m2c), bits(&s.basis.m2c));
        // another key (a hash collision), truncation at every length, one flipped byte
        assert!(decode(&bytes, "other").is_none());
        for n in 0..bytes.len() {
            assert!(decode(&bytes[..n], "key").is_none(), "truncated at {n}");
        }
        for i in (0..bytes.len()).step_by(7) {
            let mut b = bytes.clone();
            b[i] ^= 0x10;
            assert!(decode(&b, "key").is_none(), "byte {i} flipped");
        }
        // the first format (no factor section) still reads, without a factor
        let no_factor = Stored {
            factor: None,
            ..s.clone()
        };
        let v2 = encode("key", &no_factor);
        let mut v1 = MAGIC_V1.to_vec();
        v1.extend_from_slice(&v2[MAGIC.len()..v2.len() - 8 - 16]);
        let sum = fnv1a(&v1);
        v1.extend_from_slice(&sum.to_le_bytes());
        assert_eq!(decode(&v1, "key"), Some(no_factor));
    }
}
