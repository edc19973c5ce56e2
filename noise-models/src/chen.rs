//! Patch-PCA noise estimator of Chen, Zhu and Heng, "An efficient statistical method for image
//! noise level estimation", ICCV 2015.
//!
//! # Method
//! Every `p × p` patch of the frame is a vector in `d = p²` dimensions. For additive white
//! noise of variance σ², the noise part of the patch covariance is `σ² I`, while natural image
//! content concentrates in a few large eigenvalues. Chen et al. sort the eigenvalues
//! `e_0 ≤ … ≤ e_{d−1}` of the patch covariance and, for `m = d, d−1, …, 1`, take
//! `τ = mean(e_0..e_{m−1})`; the first `m` for which as many of those `m` eigenvalues lie above
//! `τ` as below it (τ is their median, i.e. they look like a single noise cluster) gives
//! `σ = √τ`. At `m = 1` the test always holds, so the loop always terminates.
//!
//! # Periodic patches (a deliberate choice)
//! Instead of the paper's non-overlapping or strided patch sampling, *all* `rows × cols` patch
//! positions are used with periodic wrap-around. The patch covariance then is exactly
//! block-Toeplitz:
//!
//! `C[(a,b),(c,e)] = R(c−a, e−b)/n − μ²`, with `R(u,v) = Σ_x f(x) f(x + (u,v))` (periodic,
//! `n = rows·cols`) and `μ` the frame mean.
//!
//! It is computed here from the mean-subtracted frame (`R_{f−μ}/n = R_f/n − μ²` exactly under
//! periodicity, but without the cancellation). Only the `p(2p−1)` lags with `u ≥ 0` are
//! evaluated (`R(−u,−v) = R(u,v)`), each a sum of contiguous-row dot products in `f64`, so the
//! cost is `O(p² · n)` with no per-patch work and no allocation in the inner loops. This uses
//! every pixel equally (a 48×48 frame is small), and makes the result independent of where
//! a patch grid would start. The wrap-around creates patches that straddle opposite edges;
//! for pyramid-WFS frames, whose borders are dark background, that adds no structure, but on
//! frames whose opposite edges differ strongly it adds large eigenvalues, which Chen's rule
//! then discards (a small loss of the noise subspace, not a bias in the noise level).
//!
//! # Known behaviour at low flux
//! The estimate is the level of the flat bottom of the patch spectrum, i.e. the *pixel-averaged*
//! noise variance: with signal-dependent (Poisson) noise it returns roughly
//! `√(mean over pixels of (RON² + signal))`, not the read noise of the dark background and not
//! the noise inside the pupils. With few photons per pixel (< ~1 e-) the discrete, skewed
//! Poisson counts are still handled (only second moments enter), but the finite-sample
//! spread of the noise eigenvalues (Marchenko–Pastur, width `~2√(d/n)`) is comparable to the
//! pupil structure, and Chen's mean-equals-median rule trims the upper part of that spread:
//! on small frames (`d/n` not small, e.g. 64/2304 for 48×48 with `p = 8`) expect an
//! underestimate of a few per cent for pure white noise.

use ndarray::ArrayView2;

use crate::error::NoiseError;
use crate::linalg::symmetric_eigenvalues_in_place;
use crate::plane::{Plane, require_size};

/// Default patch side of the Chen estimator.
pub const DEFAULT_PATCH: usize = 8;

/// Column shifts of the autocorrelation computed together in the inner loop.
const LAG_BLOCK: usize = 8;

/// Largest accepted patch side (the covariance is `p² × p²`; 32 gives 1024×1024).
pub const MAX_PATCH: usize = 32;

/// Global noise σ (e-) of a frame by Chen, Zhu & Heng's patch-PCA method with `patch × patch`
/// periodic patches (see the [module docs](self)).
///
/// # Errors
/// [`NoiseError::InvalidParameter`] when `patch` is 0 or above [`MAX_PATCH`],
/// [`NoiseError::NonFinite`] on a NaN/inf pixel, [`NoiseError::FrameTooSmall`] when the frame
/// has fewer than `patch` rows or columns.
pub fn chen_sigma(frame: ArrayView2<'_, f32>, patch: usize) -> Result<f64, NoiseError> {
    check_patch(patch)?;
    let plane = Plane::from_frame(frame)?;
    chen_sigma_plane(&plane, patch)
}

pub(crate) fn check_patch(patch: usize) -> Result<(), NoiseError> {
    if patch == 0 || patch > MAX_PATCH {
        return Err(NoiseError::InvalidParameter {
            name: "patch",
            reason: format!("must be between 1 and {MAX_PATCH}, got {patch}"),
        });
    }
    Ok(())
}

/// Chen's estimator on an already validated `f64` plane.
pub(crate) fn chen_sigma_plane(plane: &Plane, patch: usize) -> Result<f64, NoiseError> {
    require_size(plane.rows, plane.cols, patch)?;
    let mut cov = patch_covariance(plane, patch);
    let eig = symmetric_eigenvalues_in_place(&mut cov, patch * patch)?;
    Ok(chen_rule(&eig).max(0.0).sqrt())
}

/// The `p² × p²` periodic patch covariance (row-major), see the module docs.
fn patch_covariance(plane: &Plane, p: usize) -> Vec<f64> {
    let (rows, cols) = (plane.rows, plane.cols);
    let n = rows * cols;
    let mean = plane.data.iter().sum::<f64>() / n as f64;

    // Centred frame, each row extended periodically by p−1 columns on the left and enough on
    // the right that every column shift v ∈ [−(p−1), p−1] (rounded up to whole blocks of
    // `LAG_BLOCK` shifts) is a contiguous slice.
    let halo = p - 1;
    let nv = 2 * p - 1;
    let nv_padded = nv.div_ceil(LAG_BLOCK) * LAG_BLOCK;
    let width = cols + nv_padded - 1;
    let mut centred = Vec::with_capacity(n);
    centred.extend(plane.data.iter().map(|v| v - mean));
    let mut ext = vec![0.0; rows * width];
    for r in 0..rows {
        let src = &centred[r * cols..(r + 1) * cols];
        let dst = &mut ext[r * width..(r + 1) * width];
        for (k, slot) in dst.iter_mut().enumerate() {
            // (k − halo) mod cols, with k + cols − halo ≥ 0 because cols ≥ p > halo.
            *slot = src[(k + cols - halo) % cols];
        }
    }

    // lag[u][v + halo] = R(u, v) / n for u ∈ [0, p), v ∈ [−halo, halo] (columns beyond nv
    // are padding). For a fixed row pair, `LAG_BLOCK` neighbouring shifts are accumulated
    // together so that each a[c] is loaded once and the accumulators stay in registers.
    let mut lag = vec![0.0; p * nv_padded];
    for u in 0..p {
        let acc_row = &mut lag[u * nv_padded..(u + 1) * nv_padded];
        for r in 0..rows {
            let a = &centred[r * cols..(r + 1) * cols];
            let r2 = (r + u) % rows;
            let b = &ext[r2 * width..(r2 + 1) * width];
            for (block, out) in acc_row.chunks_exact_mut(LAG_BLOCK).enumerate() {
                let b = &b[block * LAG_BLOCK..];
                let mut acc = [0.0f64; LAG_BLOCK];
                for (c, &ac) in a.iter().enumerate() {
                    let window = &b[c..c + LAG_BLOCK];
                    for (slot, &bv) in acc.iter_mut().zip(window) {
                        *slot += ac * bv;
                    }
                }
                for (o, v) in out.iter_mut().zip(acc) {
                    *o += v;
                }
            }
        }
    }
    let inv_n = 1.0 / n as f64;
    lag.iter_mut().for_each(|v| *v *= inv_n);

    // C[(a,b),(c,e)] = R(c−a, e−b)/n; negative row lags use R(−u,−v) = R(u,v).
    let d = p * p;
    let mut cov = vec![0.0; d * d];
    for a in 0..p {
        for b in 0..p {
            let i = a * p + b;
            let row = &mut cov[i * d..(i + 1) * d];
            for c in 0..p {
                for e in 0..p {
                    // Shifted by `halo` to stay unsigned: u = c − a, v = e − b.
                    let value = if c >= a {
                        lag[(c - a) * nv_padded + (e + halo - b)]
                    } else {
                        lag[(a - c) * nv_padded + (b + halo - e)]
                    };
                    row[c * p + e] = value;
                }
            }
        }
    }
    cov
}

/// Chen et al.'s selection rule on eigenvalues sorted ascending: the mean of the `m` smallest
/// eigenvalues for the largest `m` at which that mean is also their median (as many above as
/// below). Returns 0 for an empty input.
pub fn chen_rule(sorted_eigenvalues: &[f64]) -> f64 {
    let e = sorted_eigenvalues;
    let mut prefix = 0.0;
    let mut sums = Vec::with_capacity(e.len());
    for &v in e {
        prefix += v;
        sums.push(prefix);
    }
    for m in (1..=e.len()).rev() {
        let head = &e[..m];
        let tau = sums[m - 1] / m as f64;
        let below = head.partition_point(|&v| v < tau);
        let above = m - head.partition_point(|&v| v <= tau);
        if below == above {
            return tau;
        }
    }
    0.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array2;

    /// Brute-force periodic patch covariance for comparison.
    fn brute_covariance(f: &Array2<f32>, p: usize) -> Vec<f64> {
        let (rows, cols) = f.dim();
        let n = rows * cols;
        let d = p * p;
        let mut mean = vec![0.0; d];
        let mut second = vec![0.0; d * d];
        let mut vecbuf = vec![0.0; d];
        for r in 0..rows {
            for c in 0..cols {
                for a in 0..p {
                    for b in 0..p {
                        vecbuf[a * p + b] = f64::from(f[[(r + a) % rows, (c + b) % cols]]);
                    }
                }
                for i in 0..d {
                    mean[i] += vecbuf[i];
                    for j in 0..d {
                        second[i * d + j] += vecbuf[i] * vecbuf[j];
                    }
                }
            }
        }
        for i in 0..d {
            mean[i] /= n as f64;
        }
        (0..d * d)
            .map(|k| second[k] / n as f64 - mean[k / d] * mean[k % d])
            .collect()
    }

    #[test]
    fn block_toeplitz_matches_brute_force() {
        let (rows, cols) = (9, 11);
        let f = Array2::from_shape_fn((rows, cols), |(r, c)| {
            ((r * 7 + c * 3) % 5) as f32 + 0.1 * (r * c) as f32 - 2.0
        });
        let plane = Plane::from_frame(f.view()).unwrap();
        for p in [1, 2, 3, 5, 9] {
            let fast = patch_covariance(&plane, p);
            let slow = brute_covariance(&f, p);
            for (x, y) in fast.iter().zip(&slow) {
                assert!((x - y).abs() < 1e-9, "p={p}: {x} vs {y}");
            }
        }
    }

    #[test]
    fn rule_on_simple_spectra() {
        assert_eq!(chen_rule(&[]), 0.0);
        assert_eq!(chen_rule(&[2.0]), 2.0);
        assert_eq!(chen_rule(&[1.0, 1.0, 1.0]), 1.0);
        // Symmetric noise cluster around 1 plus two signal eigenvalues: the signal is trimmed.
        let tau = chen_rule(&[0.9, 1.0, 1.1, 50.0, 400.0]);
        assert!((tau - 1.0).abs() < 1e-12, "{tau}");
    }
}
#[allow(missing_docs)]
pub fn tmp_cov(frame: ArrayView2<'_, f32>, p: usize) -> Vec<f64> { patch_covariance(&Plane::from_frame(frame).unwrap(), p) }
