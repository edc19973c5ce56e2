//! The OOPAO reference frames of the paper's VLT system (a compact copy in `data/oopao-vlt/`,
//! made by `data/oopao-vlt/make_fixtures.py` from `shared/reference/oopao-vlt/`) and the modal
//! scores of a denoiser on them.
//!
//! **Modal error ratio** (lower is better, 1 = no gain): with `R = pinv(IM[:, :n])` and
//! `m = R s`, `Σ‖m(denoised) − m(noiseless)‖² / Σ‖m(noisy) − m(noiseless)‖²` over all frames.
//! **Modal gain**: `Σ m_den·m_0 / Σ m_0·m_0` (1 = unbiased; a denoiser with gain g turns the loop
//! gain 0.4 into about 0.4·g). The noiseless slopes are OOPAO's own; the noisy and denoised
//! slopes are computed by [`tetrad_sim::SlopeGeometry`] (checked against OOPAO's noisy slopes in
//! the tests).

use std::path::{Path, PathBuf};

use ndarray::{Array2, Array3, ArrayView2};
use rayon::prelude::*;
use serde::Serialize;
use tetrad_denoise::Denoiser;
use tetrad_sim::SlopeGeometry;
use tetrad_sim::linalg::LeastSquares;

use crate::npy::{read_2d, read_any_f64};

/// The repository's copy of the reference data.
pub fn default_data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/oopao-vlt")
}

/// Errors loading or scoring reference data.
#[derive(Debug, thiserror::Error)]
pub enum ReferenceError {
    /// A file could not be read.
    #[error(transparent)]
    Npy(#[from] crate::npy::NpyError),
    /// Inconsistent data.
    #[error("reference data: {0}")]
    Data(String),
    /// Slope geometry problem.
    #[error(transparent)]
    Slopes(#[from] tetrad_sim::SlopeError),
    /// Denoiser failure on a frame.
    #[error("frame {frame}: {source}")]
    Denoise {
        /// Frame index.
        frame: usize,
        /// Cause.
        source: tetrad_denoise::DenoiseError,
    },
}

/// Projection of slopes on the first `n` KL modes: `m = pinv(IM[:, :n]) s` (least squares,
/// [`tetrad_sim::linalg::LeastSquares`]).
#[derive(Clone, Debug)]
pub struct ModalProjector {
    ls: LeastSquares,
}

impl ModalProjector {
    /// From an interaction matrix `[n_slopes, ≥ n]`, using its first `n` columns.
    pub fn new(im: ArrayView2<'_, f64>, n: usize) -> Result<Self, ReferenceError> {
        if n == 0 || n > im.ncols() {
            return Err(ReferenceError::Data(format!(
                "{n} modes requested from an interaction matrix with {} columns",
                im.ncols()
            )));
        }
        let a: Vec<f64> = im.slice(ndarray::s![.., ..n]).iter().copied().collect();
        let ls = LeastSquares::new(&a, im.nrows(), n)
            .map_err(|e| ReferenceError::Data(e.to_string()))?;
        Ok(ModalProjector { ls })
    }

    /// Number of modes.
    pub fn n_modes(&self) -> usize {
        self.ls.cols()
    }

    /// Modal coefficients of a slope vector.
    pub fn project(&self, s: &[f64]) -> Vec<f64> {
        self.ls.solve(s)
    }
}

/// The geometry and interaction matrix shared by all magnitudes.
#[derive(Clone, Debug)]
pub struct OopaoReference {
    /// Slope geometry (valid pixels, reference slopes).
    pub geometry: SlopeGeometry,
    /// Interaction matrix, first 125 KL modes, `[632, 125]`.
    pub im: Array2<f64>,
    dir: PathBuf,
}

/// Frames of one magnitude.
#[derive(Clone, Debug)]
pub struct MagnitudeSet {
    /// Guide-star magnitude.
    pub mag: u32,
    /// KL modes the loop controlled (the modal metric uses these).
    pub n_modes: usize,
    /// Noisy frames `[200, 48, 48]`.
    pub noisy: Array3<f32>,
    /// OOPAO's noiseless slopes `[200, 632]`.
    pub noiseless_slopes: Array2<f64>,
    /// Noiseless flux summed over the valid pixels, per frame.
    pub noiseless_valid_flux: Vec<f64>,
    /// OOPAO's noisy slopes of the first 20 frames `[20, 632]` (cross-check of our slopes).
    pub noisy_slopes_first20: Array2<f64>,
}

impl OopaoReference {
    /// Load from a folder laid out like `data/oopao-vlt/`.
    pub fn load(dir: &Path) -> Result<Self, ReferenceError> {
        let mask =
            read_2d(&dir.join("valid_pixel_mask_48x48.npy"), Some((48, 48)))?.mapv(|v| v != 0.0);
        let reference =
            read_2d(&dir.join("reference_slopes_2D.npy"), Some((40, 20)))?.mapv(|v| v as f32);
        let geometry = SlopeGeometry::vlt_48(mask.view(), reference.view())?;
        let im = read_2d(&dir.join("interaction_matrix_KL125.npy"), None)?;
        if im.nrows() != geometry.reference.len() {
            return Err(ReferenceError::Data(format!(
                "interaction matrix has {} rows for {} slopes",
                im.nrows(),
                geometry.reference.len()
            )));
        }
        Ok(OopaoReference {
            geometry,
            im,
            dir: dir.to_path_buf(),
        })
    }

    /// Load the frames of magnitude 14 (125 modes) or 16 (20 modes).
    pub fn magnitude(&self, mag: u32) -> Result<MagnitudeSet, ReferenceError> {
        let n_modes = match mag {
            14 => 125,
            16 => 20,
            _ => {
                return Err(ReferenceError::Data(format!(
                    "no reference frames at magnitude {mag} (have 14, 16)"
                )));
            }
        };
        let (shape, v) = read_any_f64(&self.dir.join(format!("frames_mag{mag}_noisy_i8.npy")))?;
        if shape.len() != 3 || shape[1] != 48 || shape[2] != 48 {
            return Err(ReferenceError::Data(format!(
                "noisy frames have shape {shape:?}"
            )));
        }
        let noisy = Array3::from_shape_vec(
            (shape[0], 48, 48),
            v.into_iter().map(|x| x as f32).collect(),
        )
        .map_err(|e| ReferenceError::Data(e.to_string()))?;
        let noiseless_slopes = read_2d(
            &self.dir.join(format!("slopes_mag{mag}_noiseless.npy")),
            Some((shape[0], 632)),
        )?;
        let noisy_slopes_first20 = read_2d(
            &self.dir.join(format!("slopes_mag{mag}_noisy_first20.npy")),
            Some((20, 632)),
        )?;
        let (_, flux) = read_any_f64(&self.dir.join(format!("valid_flux_noiseless_mag{mag}.npy")))?;
        if flux.len() != shape[0] {
            return Err(ReferenceError::Data(
                "flux file length differs from the frame count".into(),
            ));
        }
        Ok(MagnitudeSet {
            mag,
            n_modes,
            noisy,
            noiseless_slopes,
            noiseless_valid_flux: flux,
            noisy_slopes_first20,
        })
    }
}

/// Scores of one denoiser setting on one magnitude.
#[derive(Clone, Debug, Serialize, serde::Deserialize, PartialEq)]
pub struct Score {
    /// Guide-star magnitude.
    pub mag: u32,
    /// KL modes in the metric.
    pub n_modes: usize,
    /// Threshold factor α.
    pub alpha: f64,
    /// Modal error ratio (denoised vs noisy; lower is better).
    pub modal_error_ratio: f64,
    /// Modal gain of the denoised slopes on the noiseless ones (1 = unbiased).
    pub modal_gain: f64,
    /// Modal gain of the noisy slopes (reference for the above).
    pub modal_gain_noisy: f64,
    /// Mean over frames of (denoised − noiseless) flux summed over the valid pixels (e-).
    pub flux_change_mean: f64,
    /// Mean noiseless valid flux (e-), for scale.
    pub noiseless_flux_mean: f64,
    /// Mean σ̂ over frames (e-).
    pub sigma_mean: f64,
    /// Frames scored.
    pub frames: usize,
    /// The modal error ratio of an output with no modal signal at all (flat pupils: the
    /// noiseless signal energy over the noise energy); see [`ModalTally::zero_signal_ratio`].
    pub zero_signal_ratio: f64,
    /// The modal error ratio of the oracle per-mode Wiener shrinkage of the noisy slopes; see
    /// [`ModalTally::oracle_wiener_ratio`].
    pub oracle_wiener_ratio: f64,
    /// Median over the modes of the denoised coefficients' modal SNR
    /// ([`ModalTally::mode_snr`]); absent in results from before it (read as NaN).
    #[serde(default = "nan")]
    pub modal_snr_median: f64,
    /// The same of the noisy coefficients.
    #[serde(default = "nan")]
    pub modal_snr_median_noisy: f64,
}

fn nan() -> f64 {
    f64::NAN
}

/// Denoise every frame of `set` at each α (σ̂ per frame from the denoiser's noise model) and score.
pub fn score_denoiser(
    reference: &OopaoReference,
    set: &MagnitudeSet,
    denoiser: &Denoiser,
    alphas: &[f64],
) -> Result<Vec<Score>, ReferenceError> {
    score_frames(
        &FrameSet {
            mag: set.mag,
            n_modes: set.n_modes,
            noisy: &set.noisy,
            noiseless_slopes: &set.noiseless_slopes,
            noiseless_valid_flux: &set.noiseless_valid_flux,
        },
        &reference.geometry,
        reference.im.view(),
        denoiser,
        alphas,
    )
}

/// Frames to score a denoiser on: noisy frames with the noiseless slopes and valid flux of the
/// same frames (from OOPAO, or from our loop's recordings).
#[derive(Clone, Copy, Debug)]
pub struct FrameSet<'a> {
    /// Guide-star magnitude.
    pub mag: u32,
    /// KL modes of the modal metric (the loop's controlled modes).
    pub n_modes: usize,
    /// Noisy frames `[frames, rows, cols]`.
    pub noisy: &'a Array3<f32>,
    /// Noiseless slopes `[frames, slopes]`.
    pub noiseless_slopes: &'a Array2<f64>,
    /// Noiseless flux summed over the valid pixels, per frame.
    pub noiseless_valid_flux: &'a [f64],
}

/// Denoise every frame of `set` at each α and score it: modal error ratio with
/// `R = pinv(im[:, :n_modes])`, modal gain, flux change.
pub fn score_frames(
    set: &FrameSet<'_>,
    geo: &SlopeGeometry,
    im: ArrayView2<'_, f64>,
    denoiser: &Denoiser,
    alphas: &[f64],
) -> Result<Vec<Score>, ReferenceError> {
    let proj = ModalProjector::new(im, set.n_modes)?;
    let nf = set.noisy.dim().0;
    if set.noiseless_slopes.nrows() != nf || set.noiseless_valid_flux.len() != nf {
        return Err(ReferenceError::Data(format!(
            "{nf} noisy frames but {} noiseless slope vectors and {} flux values",
            set.noiseless_slopes.nrows(),
            set.noiseless_valid_flux.len()
        )));
    }
    type PerFrame = (f64, Vec<f64>, Vec<Vec<f64>>, Vec<f64>, Vec<f64>);
    let per_frame: Vec<PerFrame> = (0..nf)
        .into_par_iter()
        .map(|i| -> Result<PerFrame, ReferenceError> {
            let frame = set.noisy.index_axis(ndarray::Axis(0), i);
            let (outs, sigma) = denoiser
                .denoise_at_alphas(frame, None, alphas)
                .map_err(|source| ReferenceError::Denoise { frame: i, source })?;
            let m0 = proj.project(&set.noiseless_slopes.row(i).to_vec());
            let mn = proj.project(&geo.slopes(frame)?);
            let mut md = Vec::with_capacity(alphas.len());
            let mut flux = Vec::with_capacity(alphas.len());
            for o in &outs {
                md.push(proj.project(&geo.slopes(o.view())?));
                flux.push(geo.valid_flux(o.view()));
            }
            Ok((sigma as f64, m0, md, mn, flux))
        })
        .collect::<Result<_, _>>()?;
    let mut scores = Vec::with_capacity(alphas.len());
    for (ai, &alpha) in alphas.iter().enumerate() {
        let mut tally = ModalTally::default();
        let mut sig = 0.0;
        for (i, (sigma, m0, md, mn, flux)) in per_frame.iter().enumerate() {
            tally.add(m0, mn, &md[ai], flux[ai] - set.noiseless_valid_flux[i]);
            sig += sigma;
        }
        scores.push(Score {
            mag: set.mag,
            n_modes: set.n_modes,
            alpha,
            modal_error_ratio: tally.error_ratio(),
            modal_gain: tally.gain(),
            modal_gain_noisy: tally.gain_noisy(),
            flux_change_mean: tally.flux_change_mean(),
            noiseless_flux_mean: set.noiseless_valid_flux.iter().sum::<f64>() / nf as f64,
            sigma_mean: sig / nf as f64,
            frames: nf,
            zero_signal_ratio: tally.zero_signal_ratio(),
            oracle_wiener_ratio: tally.oracle_wiener_ratio(),
            modal_snr_median: tally.snr_median(),
            modal_snr_median_noisy: tally.snr_median_noisy(),
        });
    }
    Ok(scores)
}

/// Running sums of the modal scores over frames (see the module docs).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ModalTally {
    e_den: f64,
    e_noisy: f64,
    dot_den: f64,
    dot_noisy: f64,
    norm0: f64,
    dflux: f64,
    frames: usize,
    /// Per mode: Σ m0² and Σ (mn − m0)².
    signal_k: Vec<f64>,
    noise_k: Vec<f64>,
    /// Per mode: Σ md·m0, Σ md², Σ mn·m0, Σ mn² (the modal SNRs).
    cross_den_k: Vec<f64>,
    power_den_k: Vec<f64>,
    cross_noisy_k: Vec<f64>,
    power_noisy_k: Vec<f64>,
}

impl ModalTally {
    /// Add one frame: noiseless, noisy and denoised modal coefficients, and the denoised minus
    /// noiseless valid flux.
    pub fn add(&mut self, m0: &[f64], mn: &[f64], md: &[f64], flux_change: f64) {
        if self.signal_k.len() < m0.len() {
            for v in [
                &mut self.signal_k,
                &mut self.noise_k,
                &mut self.cross_den_k,
                &mut self.power_den_k,
                &mut self.cross_noisy_k,
                &mut self.power_noisy_k,
            ] {
                v.resize(m0.len(), 0.0);
            }
        }
        for j in 0..m0.len() {
            self.signal_k[j] += m0[j] * m0[j];
            self.noise_k[j] += (mn[j] - m0[j]).powi(2);
            self.cross_den_k[j] += md[j] * m0[j];
            self.power_den_k[j] += md[j] * md[j];
            self.cross_noisy_k[j] += mn[j] * m0[j];
            self.power_noisy_k[j] += mn[j] * mn[j];
            self.e_den += (md[j] - m0[j]).powi(2);
            self.e_noisy += (mn[j] - m0[j]).powi(2);
            self.dot_den += md[j] * m0[j];
            self.dot_noisy += mn[j] * m0[j];
            self.norm0 += m0[j] * m0[j];
        }
        self.dflux += flux_change;
        self.frames += 1;
    }
    /// Modal error ratio, denoised over noisy (lower is better).
    pub fn error_ratio(&self) -> f64 {
        self.e_den / self.e_noisy
    }
    /// Modal gain of the denoised coefficients on the noiseless ones.
    pub fn gain(&self) -> f64 {
        self.dot_den / self.norm0
    }
    /// Modal gain of the noisy coefficients.
    pub fn gain_noisy(&self) -> f64 {
        self.dot_noisy / self.norm0
    }
    /// Mean flux change per frame.
    pub fn flux_change_mean(&self) -> f64 {
        self.dflux / self.frames.max(1) as f64
    }
    /// The error ratio of an output without modal signal (`md = 0`, e.g. the noiseless
    /// flat-wavefront frame): Σ m0² / Σ (mn − m0)². A floor that shrinkage alone approaches.
    pub fn zero_signal_ratio(&self) -> f64 {
        self.norm0 / self.e_noisy
    }
    /// Modal SNR of every mode of the denoised coefficients, `γ² Σe² / Σ(m − γe)²` with
    /// `γ = Σme / Σe²` (`e` the noiseless coefficients, `m` the denoised ones, sums over the
    /// frames: second moments about zero, the frames' modal means being ≈ 0): the sensitivity
    /// squared times the signal over the noise left after the sensitivity is taken out. A
    /// filter that lowers the error by lowering γ lowers it. NaN for a mode without signal,
    /// +∞ for one measured without noise.
    pub fn mode_snr(&self) -> Vec<f64> {
        snr_of(&self.signal_k, &self.cross_den_k, &self.power_den_k)
    }
    /// [`ModalTally::mode_snr`] of the noisy coefficients.
    pub fn mode_snr_noisy(&self) -> Vec<f64> {
        snr_of(&self.signal_k, &self.cross_noisy_k, &self.power_noisy_k)
    }
    /// The median over the modes of [`ModalTally::mode_snr`] (modes without signal left out).
    pub fn snr_median(&self) -> f64 {
        median_finite_or_inf(self.mode_snr())
    }
    /// The median over the modes of [`ModalTally::mode_snr_noisy`].
    pub fn snr_median_noisy(&self) -> f64 {
        median_finite_or_inf(self.mode_snr_noisy())
    }
    /// The error ratio of the best per-mode linear shrinkage `md_k = w_k · mn_k` of the noisy
    /// modes with the true per-mode signal and noise energies of these frames (an oracle:
    /// `w_k = S_k / (S_k + N_k)`, error `Σ S_k N_k / (S_k + N_k)`). For Gaussian signal and
    /// noise no estimator from the slopes does better; a frame denoiser can only beat it by
    /// using structure the slopes' second moments do not describe.
    pub fn oracle_wiener_ratio(&self) -> f64 {
        let e: f64 = self
            .signal_k
            .iter()
            .zip(&self.noise_k)
            .map(|(s, n)| if s + n > 0.0 { s * n / (s + n) } else { 0.0 })
            .sum();
        e / self.e_noisy
    }
}

/// Per mode `γ² S / (P − γ C)`, `γ = C / S` (S = Σe², C = Σme, P = Σm²).
fn snr_of(signal: &[f64], cross: &[f64], power: &[f64]) -> Vec<f64> {
    signal
        .iter()
        .zip(cross)
        .zip(power)
        .map(|((&s, &c), &p)| {
            if s <= 0.0 {
                return f64::NAN;
            }
            let g = c / s;
            let noise = (p - g * c).max(0.0);
            if noise == 0.0 {
                f64::INFINITY
            } else {
                g * g * s / noise
            }
        })
        .collect()
}

/// The median of the values that are not NaN (NaN when none is).
fn median_finite_or_inf(mut v: Vec<f64>) -> f64 {
    v.retain(|x| !x.is_nan());
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

#[cfg(test)]
mod tests {
    use super::ModalTally;

    #[test]
    fn modal_snr_follows_its_definition_and_ignores_a_pure_gain() {
        // mode 0: e = (1, −1, 2, −2), noise (0.5, 0.5, −0.5, −0.5) ⟂ e: SNR = Σe² / Σn² = 10 / 1
        let e = [1.0, -1.0, 2.0, -2.0];
        let n = [0.5, 0.5, -0.5, -0.5];
        let mut t = ModalTally::default();
        let mut scaled = ModalTally::default();
        for i in 0..4 {
            let mn = [e[i] + n[i], 0.3];
            // a measurement that is the noisy one times 0.2: the same SNR
            t.add(&[e[i], 0.0], &mn, &[0.2 * mn[0], 0.0], 0.0);
            scaled.add(&[e[i], 0.0], &mn, &[e[i], 0.0], 0.0);
        }
        let snr = t.mode_snr_noisy();
        assert!((snr[0] - 10.0).abs() < 1e-12, "{snr:?}");
        assert!(snr[1].is_nan());
        assert!((t.mode_snr()[0] - 10.0).abs() < 1e-12);
        assert!((t.snr_median() - 10.0).abs() < 1e-12);
        // an exact measurement: infinite SNR
        assert_eq!(scaled.mode_snr()[0], f64::INFINITY);
        // the shrunk measurement has a fifth of the modal gain and the same SNR
        assert!((t.gain() - 0.2 * t.gain_noisy()).abs() < 1e-12);
    }

    #[test]
    fn floors_follow_their_closed_forms() {
        // four frames, two modes; the noise is uncorrelated with the signal over the frames.
        // mode 0: signal (1, 1, −1, −1), noise (1, −1, 1, −1): S = 4, N = 4;
        // mode 1: no signal, noise ±3: N = 36
        let m0 = [[1.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [-1.0, 0.0]];
        let n = [[1.0, 3.0], [-1.0, -3.0], [1.0, 3.0], [-1.0, -3.0]];
        // the oracle shrinkage w = S/(S+N) = (1/2, 0)
        let mut t = ModalTally::default();
        for (a, e) in m0.iter().zip(&n) {
            let mn = [a[0] + e[0], a[1] + e[1]];
            t.add(a, &mn, &[0.5 * mn[0], 0.0], 0.0);
        }
        assert!((t.zero_signal_ratio() - 4.0 / 40.0).abs() < 1e-15);
        // Σ S N / (S + N) = 4·4/8 + 0 = 2, over Σ N = 40
        assert!((t.oracle_wiener_ratio() - 2.0 / 40.0).abs() < 1e-15);
        // and the shrinkage itself scores exactly the oracle ratio
        assert!((t.error_ratio() - t.oracle_wiener_ratio()).abs() < 1e-15);
    }
}
