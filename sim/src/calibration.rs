//! Calibration, apart from the loop: the modal basis, the valid pixels and reference slopes, the
//! push-pull interaction matrix and the least-squares reconstructor, each a function of its
//! inputs alone. [`crate::System::new`] runs them in this order.

use std::path::Path;

use crate::config::{CheckedConfig, ModalBasisConfig};
use crate::error::SimError;
use crate::linalg::LeastSquares;
use crate::optics::dm::Dm;
use crate::optics::pyramid::{Pyramid, PyramidConfig};
use crate::presets::paper_modes;
use crate::slopes::SlopeGeometry;

/// A modal basis: modes-to-commands `[actuators][modes]`, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct ModalBasis {
    /// Modes-to-commands, `[actuators][n_available]` row-major.
    pub m2c: Vec<f64>,
    /// Modes in the basis.
    pub n_available: usize,
}

/// The modal basis of the configuration (`control.modal_basis`): the DM's KL modes or a
/// `.npy` file of shape `[actuators, modes]`.
pub fn modal_basis(config: &CheckedConfig, dm: &Dm) -> Result<ModalBasis, SimError> {
    let (m2c, n_available) = match &config.control.modal_basis {
        ModalBasisConfig::Kl => {
            crate::optics::kl::kl_modes(dm, &config.telescope, config.atmosphere.l0)
                .map_err(SimError::Calibration)?
        }
        ModalBasisConfig::File { path } => {
            let (shape, v) = read_npy_f64(path)?;
            if shape.len() != 2 || shape[0] != dm.n_actuators() {
                return Err(SimError::File {
                    path: path.clone(),
                    reason: format!("shape {shape:?}, expected [{}, modes]", dm.n_actuators()),
                });
            }
            (v, shape[1])
        }
    };
    Ok(ModalBasis { m2c, n_available })
}

/// The controlled modes: `control.modes`, or the paper's Table 2 for the magnitude and frame
/// rate scaled by the pupil's area against the paper's 8 m unobstructed one (the same modes
/// per subaperture: ×1 for `vlt-paper`, ×21.9 for `elt-scao`), at most the modes of the basis.
pub fn controlled_modes(config: &CheckedConfig, n_available: usize) -> Result<usize, SimError> {
    let n_modes = config
        .control
        .modes
        .unwrap_or_else(|| {
            let table = paper_modes(config.run.magnitude, config.telescope.frequency);
            let tel = &config.telescope;
            let area = (tel.diameter / 8.0).powi(2) * (1.0 - tel.obstruction.powi(2));
            // exact for the 8 m unobstructed pupil (area 1.0)
            (table as f64 * area).round() as usize
        })
        .min(n_available);
    if n_modes == 0 {
        return Err(SimError::Config {
            key: "control.modes".into(),
            reason: "no mode to control".into(),
        });
    }
    Ok(n_modes)
}

/// The slope geometry: valid pixels where the 4-pupil sum of a flat-wavefront frame at the
/// large modulation `control.valid_modulation` is above `control.valid_light_ratio` of its
/// brightest pixel, and the reference slopes of a flat wavefront through `pyramid`. Also
/// returns the mean valid-pixel intensity of that flat frame per photon (the `calibrated`
/// slope normalisation).
pub fn valid_pixels(
    config: &CheckedConfig,
    pyramid: &Pyramid,
) -> Result<(SlopeGeometry, f64), SimError> {
    let tel = &config.telescope;
    let d = pyramid.detector_size();
    let res = tel.resolution;
    let flat = vec![0.0; res * res];
    let big = Pyramid::new(
        &PyramidConfig {
            modulation: config.control.valid_modulation,
            ..config.pyramid.clone()
        },
        tel,
        config.photometry.wavelength,
    );
    let f_big = big.frame(&flat, 1.0);
    let p = res / config.pyramid.binning;
    let (n_fft, shift, bin) = (
        config.pyramid.fft_size,
        config.pyramid.face_shift,
        config.pyramid.binning,
    );
    let starts = (
        (n_fft / 2 - shift) / bin - p / 2,
        (n_fft / 2 + shift) / bin - p / 2,
    );
    let (a, b) = starts;
    let quad = |f: &[f64], r: usize, c: usize| {
        f[(a + r) * d + a + c]
            + f[(a + r) * d + b + c]
            + f[(b + r) * d + b + c]
            + f[(b + r) * d + a + c]
    };
    let max = (0..p * p)
        .map(|k| quad(&f_big, k / p, k % p))
        .fold(0.0, f64::max);
    let mut mask = ndarray::Array2::from_elem((d, d), false);
    for r in 0..p {
        for c in 0..p {
            if quad(&f_big, r, c) >= config.control.valid_light_ratio * max {
                for (r0, c0) in [(a, a), (a, b), (b, b), (b, a)] {
                    mask[[r0 + r, c0 + c]] = true;
                }
            }
        }
    }
    let zero_ref = ndarray::Array2::<f32>::zeros((2 * p, p));
    let mut geometry = SlopeGeometry::from_mask(mask.view(), zero_ref.view(), p, starts)?;
    let flat_frame = pyramid.frame(&flat, 1.0);
    let fv = frame_array(&flat_frame, d);
    geometry.reference = geometry.slopes_checked(fv.view())?;
    let flat_norm_per_photon = geometry.valid_flux(fv.view()) / geometry.n_valid() as f64;
    Ok((geometry, flat_norm_per_photon))
}

/// The push-pull interaction matrix `[slopes][modes]` (row-major) of the first `n_modes`
/// modes of `basis` at amplitude `push_pull` (m RMS of mode), modes in parallel.
pub fn interaction_matrix(
    pyramid: &Pyramid,
    dm: &Dm,
    geometry: &SlopeGeometry,
    basis: &ModalBasis,
    n_modes: usize,
    push_pull: f64,
) -> Result<Vec<f64>, SimError> {
    let columns = interaction_columns(pyramid, dm, geometry, basis, 0..n_modes, push_pull)?;
    Ok(row_major(&columns, geometry.reference.len(), n_modes))
}

/// The columns `modes` of the push-pull interaction matrix (one `Vec` of slopes per mode),
/// modes in parallel. Each column depends on its mode alone, so the columns of a range are
/// bit-identical to the same columns of [`interaction_matrix`] (what lets the calibration
/// cache extend a stored matrix by more modes).
pub fn interaction_columns(
    pyramid: &Pyramid,
    dm: &Dm,
    geometry: &SlopeGeometry,
    basis: &ModalBasis,
    modes: std::ops::Range<usize>,
    push_pull: f64,
) -> Result<Vec<Vec<f64>>, SimError> {
    use rayon::prelude::*;
    let (m2c, n_avail) = (&basis.m2c, basis.n_available);
    let d = pyramid.detector_size();
    let na = dm.n_actuators();
    let ns = geometry.reference.len();
    let opd_len = dm.opd_len();
    let amp = push_pull;
    modes
        .into_par_iter()
        .map(|k| {
            // the pull is the push with the opposite sign: one DM evaluation per mode
            let mut opd = vec![0.0; opd_len];
            let cmd: Vec<f64> = (0..na).map(|i| amp * m2c[i * n_avail + k]).collect();
            dm.opd_into(&cmd, &mut opd);
            let mut slopes = [vec![], vec![]];
            for (si, sign) in [1.0, -1.0].iter().enumerate() {
                let signed: Vec<f64> = opd.iter().map(|o| sign * o).collect();
                let f = pyramid.frame(&signed, 1.0);
                slopes[si] = geometry.slopes_checked(frame_array(&f, d).view())?;
            }
            Ok((0..ns)
                .map(|i| (slopes[0][i] - slopes[1][i]) / (2.0 * amp))
                .collect())
        })
        .collect()
}

/// The row-major `[slopes][modes]` matrix of the first `n_modes` of `columns`.
pub(crate) fn row_major(columns: &[Vec<f64>], n_slopes: usize, n_modes: usize) -> Vec<f64> {
    let mut interaction = vec![0.0; n_slopes * n_modes];
    for (k, col) in columns.iter().take(n_modes).enumerate() {
        for (i, v) in col.iter().enumerate() {
            interaction[i * n_modes + k] = *v;
        }
    }
    interaction
}

/// The least-squares reconstructor of an interaction matrix `[slopes][modes]`.
pub fn reconstructor(
    interaction: &[f64],
    n_slopes: usize,
    n_modes: usize,
) -> Result<LeastSquares, SimError> {
    reconstructor_from(interaction, n_slopes, n_modes, None)
}

/// [`reconstructor`] from a known Cholesky factor of the first modes' normal matrix (see
/// [`LeastSquares::new_from`]): the same bits, only the factor's missing rows computed.
pub fn reconstructor_from(
    interaction: &[f64],
    n_slopes: usize,
    n_modes: usize,
    known: Option<&crate::linalg::Cholesky>,
) -> Result<LeastSquares, SimError> {
    LeastSquares::new_from(interaction, n_slopes, n_modes, known)
        .map_err(|e| SimError::Calibration(e.to_string()))
}

/// A row-major `d × d` frame of f64 as the f32 array the slope code reads.
pub(crate) fn frame_array(f: &[f64], d: usize) -> ndarray::Array2<f32> {
    ndarray::Array2::from_shape_fn((d, d), |(r, c)| f[r * d + c] as f32)
}

fn read_npy_f64(path: &Path) -> Result<(Vec<usize>, Vec<f64>), SimError> {
    let err = |reason: String| SimError::File {
        path: path.to_path_buf(),
        reason,
    };
    let bytes = std::fs::read(path).map_err(|e| err(e.to_string()))?;
    let npy = npyz::NpyFile::new(&bytes[..]).map_err(|e| err(e.to_string()))?;
    let shape: Vec<usize> = npy.shape().iter().map(|&s| s as usize).collect();
    let size = match npy.dtype() {
        npyz::DType::Plain(ts) if ts.type_char() == npyz::TypeChar::Float => ts.size_field(),
        _ => 0,
    };
    let v = match size {
        4 => npy
            .into_vec::<f32>()
            .map_err(|e| err(e.to_string()))?
            .into_iter()
            .map(f64::from)
            .collect(),
        8 => npy.into_vec::<f64>().map_err(|e| err(e.to_string()))?,
        _ => return Err(err("expected a float32 or float64 array".into())),
    };
    Ok((shape, v))
}
