//! Estimation limits of one detector frame: how well any processing of a frame can measure the
//! modes at a loop's operating point.
//!
//! At an operating point (a residual OPD and the star's photons per frame) pixel `p` of the
//! frame has the expectation `μ_p(a)` for the modal coefficients `a` and the variance
//! `v_p = `[`pixel_variance`]`(μ_p)` of the detector model. Then:
//!
//! - the **Fisher information** of the frame for the modes is `J = Dᵀ V⁻¹ D`, `D = ∂μ/∂a` (the
//!   Jacobian, by central differences through the pyramid at the operating point);
//!   with the star's flux unknown (a relative flux `f`, `∂μ/∂f = μ`) it is the Schur complement
//!   `J_aa − J_af J_fa / J_ff` ([`Flux::Nuisance`]). This is the exact information of a Poisson
//!   frame without read noise, and the information of the mean of a Gaussian frame with the
//!   detector's variance otherwise; the variance's own dependence on the modes
//!   (`½ Σ ∂v ∂v / v²`, an artefact of the Gaussian approximation of Poisson counts) is left out;
//! - the **Cramér–Rao bound** of mode k is `(J⁻¹)ₖₖ`: no unbiased estimator from this frame —
//!   no denoiser followed by any reconstructor — has a smaller variance ([`Fisher::crb`]);
//! - the **Bayesian bound** `((J + C⁻¹)⁻¹)ₖₖ` with `C` the modes' prior covariance (the
//!   closed-loop residual's, diagonal here) bounds any estimator that knows that prior
//!   ([`Fisher::bayesian`]);
//! - the **pixel-domain weighted least squares** `â = (AᵀV⁻¹A)⁻¹ AᵀV⁻¹ (I − μ)`, `A = [D | μ]`,
//!   reaches the CRB with the flux as nuisance in the linear regime ([`PixelWls`]).
//!
//! Units: modal coefficients in m RMS (the basis's modes have 1 m RMS), variances in m².

use crate::System;
use crate::detector::{Defect, defect_map, pixel_variance};
use crate::error::SimError;
use crate::linalg::Cholesky;

/// Whether the star's flux is known to the estimator.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Flux {
    /// Known (the bound of the modes alone).
    Known,
    /// Unknown: a relative flux is estimated with the modes (the bound of the modes is then
    /// larger or equal).
    Nuisance,
}

/// A frame's statistics at one operating point ([`System::operating_point`]).
#[derive(Clone, Debug, PartialEq)]
pub struct OperatingPoint {
    /// Modes the Jacobian covers (the first `n_modes` of the basis).
    pub n_modes: usize,
    /// The working pixels used (row-major indices into the `side²` frame; hot and dead pixels
    /// are left out).
    pub pixels: Vec<usize>,
    /// Expected signal of each used pixel (e-).
    pub expected: Vec<f64>,
    /// `∂μ_p/∂a_k`, `[pixels][modes]` row-major (e- per m RMS).
    pub jacobian: Vec<f64>,
    /// Variance of each used pixel (e-²).
    pub variance: Vec<f64>,
}

impl System {
    /// The operating point of the residual OPD `residual` (m, `resolution²`) at `photons` per
    /// frame for the first `n_modes` modes of the basis: the expected frame, its Jacobian by
    /// central differences of `±control.push_pull` (m RMS) on each mode, and the pixels'
    /// variance under the detector model.
    pub fn operating_point(
        &self,
        residual: &[f64],
        photons: f64,
        n_modes: usize,
    ) -> Result<OperatingPoint, SimError> {
        use rayon::prelude::*;
        let res = self.config.telescope.resolution;
        if residual.len() != res * res {
            return Err(SimError::Calibration(format!(
                "operating point: a residual of {} values for a {res}×{res} pupil grid",
                residual.len()
            )));
        }
        if n_modes == 0 || n_modes > self.n_modes_available {
            return Err(SimError::Calibration(format!(
                "operating point: {n_modes} modes asked, the basis has {}",
                self.n_modes_available
            )));
        }
        if !(photons.is_finite() && photons > 0.0) {
            return Err(SimError::Calibration(format!(
                "operating point: photons per frame must be finite and > 0, got {photons}"
            )));
        }
        let d = self.pyramid.detector_size();
        let defects = defect_map(&self.config.detector, d, self.config.run.noise_seed);
        let pixels: Vec<usize> = (0..d * d).filter(|&p| defects[p] == Defect::Good).collect();
        let mean = self.pyramid.frame(residual, photons);
        let amp = self.config.control.push_pull;
        let modes = self.mode_opds(n_modes);
        let columns: Vec<Vec<f64>> = modes
            .par_iter()
            .map(|mode| {
                let push = |sign: f64| -> Vec<f64> {
                    let opd: Vec<f64> = residual
                        .iter()
                        .zip(mode)
                        .map(|(r, m)| r + sign * amp * m)
                        .collect();
                    self.pyramid.frame(&opd, photons)
                };
                let (plus, minus) = (push(1.0), push(-1.0));
                pixels
                    .iter()
                    .map(|&p| (plus[p] - minus[p]) / (2.0 * amp))
                    .collect()
            })
            .collect();
        let mut jacobian = vec![0.0; pixels.len() * n_modes];
        for (k, col) in columns.iter().enumerate() {
            for (i, v) in col.iter().enumerate() {
                jacobian[i * n_modes + k] = *v;
            }
        }
        let expected: Vec<f64> = pixels.iter().map(|&p| mean[p]).collect();
        let variance = expected
            .iter()
            .map(|&m| pixel_variance(&self.config.detector, m))
            .collect();
        Ok(OperatingPoint {
            n_modes,
            pixels,
            expected,
            jacobian,
            variance,
        })
    }
}

/// The normal matrix `AᵀV⁻¹A` of the columns `[D | μ]` (modes, then the relative flux),
/// `(n + 1)²` row-major.
fn normal_matrix(op: &OperatingPoint) -> Vec<f64> {
    let n = op.n_modes;
    let m = n + 1;
    let mut g = vec![0.0; m * m];
    for (i, (&mu, &v)) in op.expected.iter().zip(&op.variance).enumerate() {
        if v <= 0.0 {
            continue;
        }
        let w = 1.0 / v;
        let row = &op.jacobian[i * n..(i + 1) * n];
        for a in 0..m {
            let xa = if a < n { row[a] } else { mu };
            if xa == 0.0 {
                continue;
            }
            let wa = w * xa;
            for b in 0..=a {
                let xb = if b < n { row[b] } else { mu };
                g[a * m + b] += wa * xb;
            }
        }
    }
    for a in 0..m {
        for b in 0..a {
            g[b * m + a] = g[a * m + b];
        }
    }
    g
}

/// The Fisher information of a frame for the modes (`n × n`).
#[derive(Clone, Debug, PartialEq)]
pub struct Fisher {
    n: usize,
    matrix: Vec<f64>,
}

impl OperatingPoint {
    /// The Fisher information for the modes, the flux known or a nuisance.
    pub fn fisher(&self, flux: Flux) -> Fisher {
        let n = self.n_modes;
        let m = n + 1;
        let g = normal_matrix(self);
        let mut j = vec![0.0; n * n];
        let jff = g[n * m + n];
        for a in 0..n {
            for b in 0..n {
                let mut v = g[a * m + b];
                if flux == Flux::Nuisance && jff > 0.0 {
                    v -= g[a * m + n] * g[b * m + n] / jff;
                }
                j[a * n + b] = v;
            }
        }
        Fisher { n, matrix: j }
    }
}

impl Fisher {
    /// From a matrix (`n × n` row-major, symmetric); for tests and other models.
    pub fn from_matrix(matrix: Vec<f64>, n: usize) -> Result<Fisher, SimError> {
        if matrix.len() != n * n || n == 0 {
            return Err(SimError::Calibration(format!(
                "Fisher information of {} values is not {n}×{n}",
                matrix.len()
            )));
        }
        Ok(Fisher { n, matrix })
    }

    /// Modes.
    pub fn n(&self) -> usize {
        self.n
    }

    /// The matrix, `n × n` row-major.
    pub fn matrix(&self) -> &[f64] {
        &self.matrix
    }

    /// The Cramér–Rao bound of every mode, `(J⁻¹)ₖₖ` (m²).
    pub fn crb(&self) -> Result<Vec<f64>, SimError> {
        Ok(factor(&self.matrix, self.n, "Fisher information")?.inverse_diagonal())
    }

    /// The Bayesian bound of every mode with independent priors of variance `prior` (m²):
    /// `((J + diag(1/prior))⁻¹)ₖₖ`. A zero or non-finite prior variance is an error.
    pub fn bayesian(&self, prior: &[f64]) -> Result<Vec<f64>, SimError> {
        if prior.len() != self.n {
            return Err(SimError::Calibration(format!(
                "Bayesian bound: {} prior variances for {} modes",
                prior.len(),
                self.n
            )));
        }
        if let Some((k, c)) = prior
            .iter()
            .enumerate()
            .find(|(_, c)| !(c.is_finite() && **c > 0.0))
        {
            return Err(SimError::Calibration(format!(
                "Bayesian bound: the prior variance of mode {k} must be finite and > 0, got {c}"
            )));
        }
        let mut a = self.matrix.clone();
        for (k, c) in prior.iter().enumerate() {
            a[k * self.n + k] += 1.0 / c;
        }
        Ok(factor(&a, self.n, "posterior information")?.inverse_diagonal())
    }
}

fn factor(a: &[f64], n: usize, what: &str) -> Result<Cholesky, SimError> {
    Cholesky::new(a, n).map_err(|e| {
        SimError::Calibration(format!(
            "{what} of {n} modes is not positive definite ({e}): a mode the frame does not see"
        ))
    })
}

/// The pixel-domain weighted least-squares measurement of the modes about an operating point
/// (`â = (AᵀV⁻¹A)⁻¹ AᵀV⁻¹ (I − μ)`, `A = [D | μ]`, the flux a nuisance): unbiased in the linear
/// regime, with the covariance of the CRB ([`Flux::Nuisance`]).
#[derive(Clone, Debug)]
pub struct PixelWls {
    n_modes: usize,
    pixels: Vec<usize>,
    expected: Vec<f64>,
    /// `(AᵀV⁻¹A)⁻¹ AᵀV⁻¹`, `[modes + 1][pixels]` row-major.
    weights: Vec<f64>,
}

impl PixelWls {
    /// The estimator of an operating point.
    pub fn new(op: &OperatingPoint) -> Result<PixelWls, SimError> {
        let n = op.n_modes;
        let m = n + 1;
        let chol = factor(&normal_matrix(op), m, "normal matrix")?;
        let np = op.pixels.len();
        let mut weights = vec![0.0; m * np];
        let mut col = vec![0.0; m];
        for i in 0..np {
            let v = op.variance[i];
            let w = if v > 0.0 { 1.0 / v } else { 0.0 };
            col[..n].copy_from_slice(&op.jacobian[i * n..(i + 1) * n]);
            col[n] = op.expected[i];
            col.iter_mut().for_each(|x| *x *= w);
            chol.solve_in_place(&mut col);
            for (a, x) in col.iter().enumerate() {
                weights[a * np + i] = *x;
            }
        }
        Ok(PixelWls {
            n_modes: n,
            pixels: op.pixels.clone(),
            expected: op.expected.clone(),
            weights,
        })
    }

    /// Modes measured.
    pub fn n_modes(&self) -> usize {
        self.n_modes
    }

    /// The modal coefficients (m RMS) of a frame (`side²` values, row-major, e-) and the
    /// relative flux change, as `(modes, flux)`.
    pub fn estimate(&self, frame: &[f32]) -> (Vec<f64>, f64) {
        let np = self.pixels.len();
        let resid: Vec<f64> = self
            .pixels
            .iter()
            .zip(&self.expected)
            .map(|(&p, &mu)| f64::from(frame[p]) - mu)
            .collect();
        let mut out: Vec<f64> = (0..=self.n_modes)
            .map(|a| {
                self.weights[a * np..(a + 1) * np]
                    .iter()
                    .zip(&resid)
                    .map(|(w, r)| w * r)
                    .sum()
            })
            .collect();
        let flux = out.pop().unwrap_or(0.0);
        (out, flux)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A toy linear Gaussian model: 3 parameters, 6 "pixels", known D and V.
    fn toy() -> OperatingPoint {
        let jacobian = vec![
            1.0, 0.0, 0.5, //
            0.0, 2.0, 0.0, //
            1.0, 1.0, 0.0, //
            -1.0, 0.5, 1.0, //
            0.3, 0.0, -2.0, //
            0.0, -1.0, 1.0,
        ];
        OperatingPoint {
            n_modes: 3,
            pixels: (0..6).collect(),
            expected: vec![10.0, 20.0, 5.0, 8.0, 12.0, 3.0],
            jacobian,
            variance: vec![2.0, 4.0, 1.0, 3.0, 2.5, 1.5],
        }
    }

    #[test]
    fn fisher_of_a_linear_gaussian_model_is_its_closed_form() {
        let op = toy();
        let j = op.fisher(Flux::Known);
        // J_ab = Σ_p D_pa D_pb / v_p, written out
        for a in 0..3 {
            for b in 0..3 {
                let want: f64 = (0..6)
                    .map(|p| op.jacobian[p * 3 + a] * op.jacobian[p * 3 + b] / op.variance[p])
                    .sum();
                assert!((j.matrix()[a * 3 + b] - want).abs() < 1e-12);
            }
        }
        // with the flux as nuisance: the Schur complement, never more information
        let jn = op.fisher(Flux::Nuisance);
        let (crb, crb_n) = (j.crb().unwrap(), jn.crb().unwrap());
        for k in 0..3 {
            assert!(crb_n[k] >= crb[k] - 1e-15, "{crb_n:?} vs {crb:?}");
        }
        // a diagonal Fisher information: CRB 1/J, Bayesian 1/(J + 1/c)
        let f = Fisher::from_matrix(vec![4.0, 0.0, 0.0, 0.25], 2).unwrap();
        assert_eq!(f.crb().unwrap(), vec![0.25, 4.0]);
        let b = f.bayesian(&[1.0, 1.0]).unwrap();
        assert!(
            (b[0] - 0.2).abs() < 1e-15 && (b[1] - 0.8).abs() < 1e-15,
            "{b:?}"
        );
        assert!(f.bayesian(&[1.0, 0.0]).is_err());
        assert!(Fisher::from_matrix(vec![0.0; 4], 2).unwrap().crb().is_err());
    }

    #[test]
    fn pixel_wls_is_unbiased_and_exact_on_a_linear_model() {
        let op = toy();
        let wls = PixelWls::new(&op).unwrap();
        // a frame μ + D a + μ δf is estimated exactly
        let a = [0.3, -0.2, 0.7];
        let df = 0.05;
        let frame: Vec<f32> = (0..6)
            .map(|p| {
                let lin: f64 = (0..3).map(|k| op.jacobian[p * 3 + k] * a[k]).sum();
                (op.expected[p] * (1.0 + df) + lin) as f32
            })
            .collect();
        let (est, flux) = wls.estimate(&frame);
        for k in 0..3 {
            assert!((est[k] - a[k]).abs() < 1e-5, "{est:?}");
        }
        assert!((flux - df).abs() < 1e-5);
    }
}
