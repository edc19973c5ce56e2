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
//! evaluated (`R(−u,−v) = R(u,v)`), as contiguous-row products accumulated in `f64`, so the
//! cost is `O(p² · n)` with no per-patch work and no allocation in the inner loops. The same
//! symmetry makes `C` centrosymmetric, so its spectrum is obtained exactly from two
//! half-size symmetric eigenproblems (see `patch_spectrum` in the source), solved with
//! [`crate::linalg`]. Periodic patches use
//! every pixel equally (a 48×48 frame is small), and makes the result independent of where
//! a patch grid would start. The wrap-around creates patches that straddle opposite edges;
//! for pyramid-WFS frames, whose borders are dark background, that adds no structure, but on
//! frames whose opposite edges differ strongly it adds large eigenvalues, which Chen's rule
//! then discards (a small loss of the noise subspace, not a bias in the noise level).
//!
//! # Known behaviour at low flux
//! Only second moments enter, so the estimate is the level of the flat bottom of the patch
//! spectrum, i.e. the *pixel-averaged* noise variance. With signal-dependent (Poisson) noise
//! that is `√(RON² + mean photon count)`, neither the read noise of the dark background nor the
//! noise inside the pupils. The discreteness of low photon counts does no harm: on flat 48×48
//! Poisson frames of λ = 0.2 e- it gives 0.443 for σ = 0.447 (mean of 20 frames). On the
//! 48×48 four-pupil test frame (RON 1 e-, 55% of pixels in pupils) it follows the
//! pixel-averaged σ within ~5% up to ~2 e-/px (flux 0.5: 1.11 for 1.13; flux 2: 1.48 for
//! 1.45). At higher flux the sharp pupil edges spread signal over many patch eigenvalues that
//! the mean-equals-median rule cannot separate from noise, and σ rises above the pixel
//! average (flux 10: 2.96 for 2.55; flux 30: 5.95, above even the in-pupil 5.57).
//! With `d/n` not small (64/2304 for 48×48 and `p = 8`) the Marchenko–Pastur spread of the
//! noise eigenvalues is skewed and the rule trims its upper side: expect a −2% bias on pure
//! white noise (−1% on 128×128). The numbers come from `tests/survey.rs`.

use ndarray::ArrayView2;

use crate::NoiseScratch;
use crate::error::NoiseError;
use crate::linalg::{EigenScratch, symmetric_eigenvalues_pair_with};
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
    chen_sigma_with(frame, patch, &mut NoiseScratch::default())
}

/// [`chen_sigma`] with the reusable buffers of `scratch`: the same σ, bit for bit, and no heap
/// allocation once `scratch` has served a frame of this size and patch (and no larger one
/// has shrunk it: buffers only grow).
///
/// # Errors
/// As [`chen_sigma`].
pub fn chen_sigma_with(
    frame: ArrayView2<'_, f32>,
    patch: usize,
    scratch: &mut NoiseScratch,
) -> Result<f64, NoiseError> {
    check_patch(patch)?;
    scratch.plane.fill_from_frame(frame)?;
    chen_sigma_plane_with(&scratch.plane, patch, &mut scratch.chen)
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

/// Every buffer of one Chen estimate, kept between estimates (contents are always overwritten
/// or zeroed before use).
#[derive(Clone, Debug, Default)]
pub(crate) struct ChenScratch {
    lag_buffers: LagBuffers,
    lags: Lags,
    spectrum: SpectrumScratch,
    /// Prefix sums of Chen's rule.
    sums: Vec<f64>,
}

/// Chen's estimator on an already validated `f64` plane, with the buffers of `scratch`.
pub(crate) fn chen_sigma_plane_with(
    plane: &Plane,
    patch: usize,
    scratch: &mut ChenScratch,
) -> Result<f64, NoiseError> {
    require_size(plane.rows, plane.cols, patch)?;
    let ChenScratch {
        lag_buffers,
        lags,
        spectrum,
        sums,
    } = scratch;
    lags.fill(plane, patch, lag_buffers);
    let eig = patch_spectrum_into(lags, spectrum)?;
    Ok(chen_rule_with(eig, sums).max(0.0).sqrt())
}

/// The working buffers of [`Lags::fill`].
#[derive(Clone, Debug, Default)]
struct LagBuffers {
    /// The mean-subtracted frame.
    centred: Vec<f64>,
    /// Its rows extended periodically.
    ext: Vec<f64>,
    /// The (row lag, block of shifts) jobs.
    jobs: Vec<(usize, usize)>,
}

/// `R(u, v)/n` of the mean-subtracted frame for `u ∈ [0, p)`, `v ∈ [−(p−1), p−1]`.
#[derive(Clone, Debug, Default)]
struct Lags {
    p: usize,
    /// Row stride of `table` (`2p − 1` rounded up to whole `LAG_BLOCK`s).
    stride: usize,
    /// `table[u * stride + v + p − 1] = R(u, v) / n`; entries past `2p − 1` are padding.
    table: Vec<f64>,
}

impl Lags {
    #[cfg(test)]
    fn of(plane: &Plane, p: usize) -> Self {
        let mut lags = Self::default();
        lags.fill(plane, p, &mut LagBuffers::default());
        lags
    }

    /// The lags of `plane` for `p × p` patches, into this table (buffers reused).
    fn fill(&mut self, plane: &Plane, p: usize, buffers: &mut LagBuffers) {
        let LagBuffers { centred, ext, jobs } = buffers;
        let (rows, cols) = (plane.rows, plane.cols);
        let n = rows * cols;
        let mean = plane.data.iter().sum::<f64>() / n as f64;

        // Centred frame, each row extended periodically by p−1 columns on the left and enough
        // on the right that every column shift v ∈ [−(p−1), p−1] (rounded up to whole blocks
        // of `LAG_BLOCK` shifts) is a contiguous slice.
        let halo = p - 1;
        let stride = (2 * p - 1).div_ceil(LAG_BLOCK) * LAG_BLOCK;
        let width = cols + stride - 1;
        centred.clear();
        centred.extend(plane.data.iter().map(|v| v - mean));
        ext.clear();
        ext.resize(rows * width, 0.0);
        for r in 0..rows {
            let src = &centred[r * cols..(r + 1) * cols];
            let dst = &mut ext[r * width..(r + 1) * width];
            // dst[k] = src[(k − halo) mod cols] (k + cols − halo ≥ 0 because cols ≥ p > halo),
            // as runs of whole periods
            let mut from = cols - halo;
            let mut pos = 0;
            while pos < width {
                let len = (cols - from).min(width - pos);
                dst[pos..pos + len].copy_from_slice(&src[from..from + len]);
                pos += len;
                from = 0;
            }
        }

        // For a fixed row pair, `LAG_BLOCK` neighbouring shifts are accumulated together so
        // that each a[c] is loaded once and the accumulators stay in registers. Every
        // (row lag u, block of shifts) is a "job"; `JOBS` jobs run side by side over the
        // columns (independent addition chains: the loop is not bound by the add latency).
        // Each entry is still the sum over rows r, in order, of the sum over columns c, in
        // order, of the rounded products.
        const JOBS: usize = 4;
        let blocks = stride / LAG_BLOCK;
        jobs.clear();
        jobs.extend((0..p).flat_map(|u| (0..blocks).map(move |block| (u, block))));
        let table = &mut self.table;
        table.clear();
        table.resize(p * stride, 0.0);
        for r in 0..rows {
            let a = &centred[r * cols..(r + 1) * cols];
            for chunk in jobs.chunks(JOBS) {
                // the windows of the jobs (a job past the end repeats the first, discarded)
                let win: [&[f64]; JOBS] = std::array::from_fn(|j| {
                    let (u, block) = chunk[j.min(chunk.len() - 1)];
                    let r2 = (r + u) % rows;
                    &ext[r2 * width + block * LAG_BLOCK..(r2 + 1) * width]
                });
                // slices of exactly the length read: the bounds checks fold away
                let n = cols + LAG_BLOCK - 1;
                let (w0, w1, w2, w3) = (&win[0][..n], &win[1][..n], &win[2][..n], &win[3][..n]);
                let mut acc0 = [0.0f64; LAG_BLOCK];
                let mut acc1 = [0.0f64; LAG_BLOCK];
                let mut acc2 = [0.0f64; LAG_BLOCK];
                let mut acc3 = [0.0f64; LAG_BLOCK];
                for (c, &ac) in a.iter().enumerate() {
                    let b0: &[f64; LAG_BLOCK] = w0[c..c + LAG_BLOCK].try_into().expect("block");
                    let b1: &[f64; LAG_BLOCK] = w1[c..c + LAG_BLOCK].try_into().expect("block");
                    let b2: &[f64; LAG_BLOCK] = w2[c..c + LAG_BLOCK].try_into().expect("block");
                    let b3: &[f64; LAG_BLOCK] = w3[c..c + LAG_BLOCK].try_into().expect("block");
                    for l in 0..LAG_BLOCK {
                        acc0[l] += ac * b0[l];
                        acc1[l] += ac * b1[l];
                        acc2[l] += ac * b2[l];
                        acc3[l] += ac * b3[l];
                    }
                }
                let acc = [acc0, acc1, acc2, acc3];
                for (&(u, block), acc) in chunk.iter().zip(&acc) {
                    let out = &mut table[u * stride + block * LAG_BLOCK..][..LAG_BLOCK];
                    for (o, v) in out.iter_mut().zip(acc) {
                        *o += v;
                    }
                }
            }
        }
        let inv_n = 1.0 / n as f64;
        table.iter_mut().for_each(|v| *v *= inv_n);
        self.p = p;
        self.stride = stride;
    }

    /// Covariance entry `C[i][j]` between patch offsets `i = a·p + b` and `j = c·p + e`:
    /// `R(c−a, e−b)/n`, using `R(−u,−v) = R(u,v)` for negative row lags.
    #[inline]
    fn cov(&self, i: usize, j: usize) -> f64 {
        let p = self.p;
        self.cov_at((i / p, i % p), (j / p, j % p))
    }

    /// [`Lags::cov`] between the patch offsets `(a, b)` and `(c, e)`.
    #[inline]
    fn cov_at(&self, (a, b): (usize, usize), (c, e): (usize, usize)) -> f64 {
        let halo = self.p - 1;
        if c >= a {
            self.table[(c - a) * self.stride + (e + halo - b)]
        } else {
            self.table[(a - c) * self.stride + (b + halo - e)]
        }
    }
}

/// All `p²` eigenvalues of the periodic patch covariance, ascending.
///
/// The covariance is centrosymmetric: with `i' = p² − 1 − i` (the patch offset `(a, b)`
/// reflected to `(p−1−a, p−1−b)`), `C[i'][j'] = C[i][j]` because `R(−u,−v) = R(u,v)`. In the
/// orthonormal basis of symmetric `(e_i + e_{i'})/√2` and antisymmetric `(e_i − e_{i'})/√2`
/// vectors it splits exactly into two blocks, `S[i][j] = C[i][j] + C[i][j']` and
/// `A[i][j] = C[i][j] − C[i][j']` (for odd `p²` the centre offset joins `S` with the coupling
/// `√2·C[i][centre]`). Two half-size eigenproblems cost a quarter of the Householder work and
/// half of the QR work of the full one.
#[cfg(test)]
fn patch_spectrum(lags: &Lags) -> Result<Vec<f64>, NoiseError> {
    let mut scratch = SpectrumScratch::default();
    patch_spectrum_into(lags, &mut scratch)?;
    Ok(scratch.eig)
}

/// The buffers of [`patch_spectrum_into`].
#[derive(Clone, Debug, Default)]
struct SpectrumScratch {
    /// The symmetric and antisymmetric blocks.
    sym: Vec<f64>,
    anti: Vec<f64>,
    /// Patch offsets (row, col) of every index.
    offsets: Vec<(usize, usize)>,
    eigen: EigenScratch,
    /// The spectrum, ascending.
    eig: Vec<f64>,
}

/// [`patch_spectrum`] with the buffers of `scratch`; the spectrum is left in (and returned
/// from) `scratch.eig`.
fn patch_spectrum_into<'s>(
    lags: &Lags,
    scratch: &'s mut SpectrumScratch,
) -> Result<&'s [f64], NoiseError> {
    let SpectrumScratch {
        sym,
        anti,
        offsets,
        eigen,
        eig,
    } = scratch;
    let d = lags.p * lags.p;
    let h = d / 2;
    let centre = d % 2 == 1;
    let hs = h + usize::from(centre);
    // zeroed: the upper triangles are never written (and must be finite)
    sym.clear();
    sym.resize(hs * hs, 0.0);
    anti.clear();
    anti.resize(h * h, 0.0);
    // patch offsets (row, col) of every index, without a division per entry
    offsets.clear();
    offsets.extend((0..d).map(|i| (i / lags.p, i % lags.p)));
    // Only the lower triangles are read by the eigenvalue routine.
    for i in 0..h {
        for j in 0..=i {
            let direct = lags.cov_at(offsets[i], offsets[j]);
            let mirrored = lags.cov_at(offsets[i], offsets[d - 1 - j]);
            sym[i * hs + j] = direct + mirrored;
            anti[i * h + j] = direct - mirrored;
        }
    }
    if centre {
        for j in 0..h {
            sym[h * hs + j] = std::f64::consts::SQRT_2 * lags.cov(h, j);
        }
        sym[h * hs + h] = lags.cov(h, h);
    }
    let (sym_eig, anti_eig) = symmetric_eigenvalues_pair_with(sym, hs, anti, h, eigen)?;
    eig.clear();
    eig.extend_from_slice(sym_eig);
    eig.extend_from_slice(anti_eig);
    // (a total order: the sorted sequence is unique, whatever the algorithm)
    eig.sort_unstable_by(f64::total_cmp);
    Ok(eig)
}

/// Chen et al.'s selection rule on eigenvalues sorted ascending: the mean of the `m` smallest
/// eigenvalues for the largest `m` at which that mean is also their median (as many above as
/// below). Returns 0 for an empty input.
pub fn chen_rule(sorted_eigenvalues: &[f64]) -> f64 {
    chen_rule_with(
        sorted_eigenvalues,
        &mut Vec::with_capacity(sorted_eigenvalues.len()),
    )
}

/// [`chen_rule`] with `sums` as the buffer of its prefix sums.
fn chen_rule_with(sorted_eigenvalues: &[f64], sums: &mut Vec<f64>) -> f64 {
    let e = sorted_eigenvalues;
    let mut prefix = 0.0;
    sums.clear();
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
        mean.iter_mut().for_each(|m| *m /= n as f64);
        (0..d * d)
            .map(|k| second[k] / n as f64 - mean[k / d] * mean[k % d])
            .collect()
    }

    fn full_covariance(lags: &Lags) -> Vec<f64> {
        let d = lags.p * lags.p;
        (0..d * d).map(|k| lags.cov(k / d, k % d)).collect()
    }

    fn test_frame(rows: usize, cols: usize) -> Array2<f32> {
        Array2::from_shape_fn((rows, cols), |(r, c)| {
            ((r * 7 + c * 3) % 5) as f32 + 0.1 * (r * c) as f32 - 2.0 + ((r * r + 3 * c) % 7) as f32
        })
    }

    #[test]
    fn block_toeplitz_matches_brute_force() {
        let f = test_frame(9, 11);
        let plane = Plane::from_frame(f.view()).unwrap();
        for p in [1, 2, 3, 5, 9] {
            let fast = full_covariance(&Lags::of(&plane, p));
            let slow = brute_covariance(&f, p);
            for (x, y) in fast.iter().zip(&slow) {
                assert!((x - y).abs() < 1e-9, "p={p}: {x} vs {y}");
            }
        }
    }

    #[test]
    fn centrosymmetric_split_keeps_the_spectrum() {
        let f = test_frame(13, 12);
        let plane = Plane::from_frame(f.view()).unwrap();
        for p in [1, 2, 3, 4, 5, 8] {
            let lags = Lags::of(&plane, p);
            let split = patch_spectrum(&lags).unwrap();
            let full =
                crate::linalg::symmetric_eigenvalues(&full_covariance(&lags), p * p).unwrap();
            assert_eq!(split.len(), full.len());
            let scale = full.iter().fold(1.0f64, |m, v| m.max(v.abs()));
            for (x, y) in split.iter().zip(&full) {
                assert!((x - y).abs() < 1e-11 * scale, "p={p}: {x} vs {y}");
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
