//! Eigenvalues of small dense real symmetric matrices.
//!
//! Two stages, eigenvalues only (no eigenvectors are accumulated):
//!
//! 1. [`tridiagonalize`]: Householder reflections `H = I − β v vᵀ` reduce the matrix to a
//!    similar symmetric tridiagonal one, column by column.
//! 2. [`tridiagonal_eigenvalues`]: implicit symmetric QR steps with the Wilkinson shift, done as
//!    a chase of a single bulge with Givens rotations, with deflation of negligible
//!    off-diagonal entries.
//!
//! The cost is about `4n³/3` flops for the reduction plus `O(n²)` for the QR stage, which for
//! the 64×64 patch covariances of the Chen estimator is a few tens of microseconds. Everything
//! is sequential and in a fixed order, so results are bit-for-bit reproducible.

use crate::error::NoiseError;

/// Implicit QR steps allowed per eigenvalue before [`NoiseError::NoConvergence`] is returned.
/// Wilkinson-shifted QR needs two or three per eigenvalue in practice.
const STEPS_PER_EIGENVALUE: usize = 30;

/// All eigenvalues of the symmetric `n × n` matrix stored row-major in `matrix`, in ascending
/// order.
///
/// Only the lower triangle (`j ≤ i`) is read; the matrix is assumed symmetric. The input is
/// left untouched; see [`symmetric_eigenvalues_in_place`] to avoid the copy.
///
/// # Errors
/// [`NoiseError::InvalidParameter`] when `matrix.len() != n * n` or an entry is not finite,
/// [`NoiseError::NoConvergence`] if the QR iteration stalls (not observed on finite input).
pub fn symmetric_eigenvalues(matrix: &[f64], n: usize) -> Result<Vec<f64>, NoiseError> {
    let mut work = matrix.to_vec();
    symmetric_eigenvalues_in_place(&mut work, n)
}

/// Same as [`symmetric_eigenvalues`], but uses `matrix` as workspace (its contents are
/// destroyed).
///
/// # Errors
/// As [`symmetric_eigenvalues`].
pub fn symmetric_eigenvalues_in_place(matrix: &mut [f64], n: usize) -> Result<Vec<f64>, NoiseError> {
    check_square(matrix, n)?;
    let (mut diag, mut off) = tridiagonalize(matrix, n)?;
    tridiagonal_eigenvalues(&mut diag, &mut off)?;
    Ok(diag)
}

fn check_square(matrix: &[f64], n: usize) -> Result<(), NoiseError> {
    if matrix.len() != n.checked_mul(n).unwrap_or(usize::MAX) {
        return Err(NoiseError::InvalidParameter {
            name: "matrix",
            reason: format!("has {} entries, expected {n}x{n}", matrix.len()),
        });
    }
    if let Some(pos) = matrix.iter().position(|v| !v.is_finite()) {
        return Err(NoiseError::InvalidParameter {
            name: "matrix",
            reason: format!("entry ({}, {}) is not finite", pos / n, pos % n),
        });
    }
    Ok(())
}

/// Reduce the symmetric `n × n` row-major `matrix` to tridiagonal form by Householder
/// similarity transforms, returning `(diagonal, off_diagonal)` with `n` and `n − 1` entries
/// (`off_diagonal[k]` couples rows `k` and `k + 1`).
///
/// Only the lower triangle (`j ≤ i`) is read; the matrix is used as workspace and destroyed.
///
/// # Errors
/// [`NoiseError::InvalidParameter`] when `matrix.len() != n * n` or an entry is not finite.
pub fn tridiagonalize(matrix: &mut [f64], n: usize) -> Result<(Vec<f64>, Vec<f64>), NoiseError> {
    check_square(matrix, n)?;
    if n == 0 {
        return Ok((Vec::new(), Vec::new()));
    }
    // Only the lower triangle (j ≤ i) is read and updated from here on.
    let mut off = vec![0.0; n - 1];
    let mut v = vec![0.0; n];
    let mut w = vec![0.0; n];
    for k in 0..n.saturating_sub(2) {
        let m = n - k - 1;
        let base = (k + 1) * n + (k + 1);
        // x = column k below the diagonal.
        let v = &mut v[..m];
        for (i, vi) in v.iter_mut().enumerate() {
            *vi = matrix[base + i * n - 1];
        }
        let x0 = v[0];
        let tail: f64 = v[1..].iter().map(|t| t * t).sum();
        if tail == 0.0 {
            // Already zero below the subdiagonal: nothing to annihilate.
            off[k] = x0;
            continue;
        }
        let norm = (x0 * x0 + tail).sqrt();
        // Reflect x onto alpha·e1 with the sign that avoids cancellation in v0 = x0 − alpha.
        let alpha = if x0 > 0.0 { -norm } else { norm };
        v[0] = x0 - alpha;
        let vtv = tail + v[0] * v[0];
        if !vtv.is_normal() {
            off[k] = x0;
            continue;
        }
        let beta = 2.0 / vtv;
        // w = B v over the trailing block B = A[k+1.., k+1..], from its lower triangle:
        // row i contributes B[i][..i]·v[..i] + B[i][i] v[i] to w[i], and v[i] B[i][..i] to
        // w[..i] (the mirrored upper part).
        let w = &mut w[..m];
        w.fill(0.0);
        for i in 0..m {
            let row = &matrix[base + i * n..base + i * n + i + 1];
            let (lower, diag) = row.split_at(i);
            let vi = v[i];
            let (w_head, w_rest) = w.split_at_mut(i);
            for (wj, &bij) in w_head.iter_mut().zip(lower) {
                *wj += bij * vi;
            }
            w_rest[0] += dot(lower, &v[..i]) + diag[0] * vi;
        }
        // p = β B v;  w ← p − (β vᵀp / 2) v;  B ← B − v wᵀ − w vᵀ (lower triangle).
        w.iter_mut().for_each(|wi| *wi *= beta);
        let kappa = 0.5 * beta * dot(v, w);
        for (wi, vi) in w.iter_mut().zip(v.iter()) {
            *wi -= kappa * vi;
        }
        for i in 0..m {
            let (vi, wi) = (v[i], w[i]);
            let row = &mut matrix[base + i * n..base + i * n + i + 1];
            for ((bij, vj), wj) in row.iter_mut().zip(&v[..=i]).zip(&w[..=i]) {
                *bij -= vi * wj + wi * vj;
            }
        }
        off[k] = alpha;
    }
    if n >= 2 {
        off[n - 2] = matrix[(n - 1) * n + (n - 2)];
    }
    let diag = (0..n).map(|k| matrix[k * n + k]).collect();
    Ok((diag, off))
}

/// Eigenvalues of the symmetric tridiagonal matrix with diagonal `diag` (length `n`) and
/// off-diagonal `off` (length `n − 1`, or `n` with the last entry ignored).
///
/// On success `diag` holds the eigenvalues in ascending order and `off` is zeroed.
///
/// # Errors
/// [`NoiseError::InvalidParameter`] on mismatched lengths or non-finite entries,
/// [`NoiseError::NoConvergence`] if the iteration budget is exhausted.
pub fn tridiagonal_eigenvalues(diag: &mut [f64], off: &mut [f64]) -> Result<(), NoiseError> {
    let n = diag.len();
    if n == 0 {
        return Ok(());
    }
    if off.len() + 1 != n && off.len() != n {
        return Err(NoiseError::InvalidParameter {
            name: "off",
            reason: format!("has {} entries, expected {}", off.len(), n - 1),
        });
    }
    if diag.iter().chain(off[..n - 1].iter()).any(|v| !v.is_finite()) {
        return Err(NoiseError::InvalidParameter {
            name: "tridiagonal",
            reason: "entries must be finite".to_owned(),
        });
    }
    let budget = STEPS_PER_EIGENVALUE * n;
    let mut steps = 0usize;
    let mut hi = n - 1;
    while hi > 0 {
        if negligible(diag, off, hi - 1) {
            off[hi - 1] = 0.0;
            hi -= 1;
            continue;
        }
        // Largest unreduced block [lo, hi] ending at hi.
        let mut lo = hi - 1;
        while lo > 0 && !negligible(diag, off, lo - 1) {
            lo -= 1;
        }
        if lo > 0 {
            off[lo - 1] = 0.0;
        }
        if steps == budget {
            return Err(NoiseError::NoConvergence { iterations: steps });
        }
        steps += 1;
        qr_step(diag, off, lo, hi);
    }
    off.iter_mut().for_each(|e| *e = 0.0);
    diag.sort_unstable_by(f64::total_cmp);
    Ok(())
}

/// Whether `off[k]` is negligible next to its two diagonal neighbours.
#[inline]
fn negligible(diag: &[f64], off: &[f64], k: usize) -> bool {
    off[k].abs() <= f64::EPSILON * (diag[k].abs() + diag[k + 1].abs())
}

/// One implicit symmetric QR step with Wilkinson shift on the unreduced block `[lo, hi]`.
///
/// The shift is the eigenvalue of the trailing 2×2 block closer to `diag[hi]`. A Givens
/// rotation in plane `(lo, lo+1)` built from the first column of `T − μI` creates a bulge at
/// `(lo+2, lo)`, which the following rotations chase off the bottom of the block.
fn qr_step(diag: &mut [f64], off: &mut [f64], lo: usize, hi: usize) {
    let half_gap = 0.5 * (diag[hi - 1] - diag[hi]);
    let coupling = off[hi - 1];
    let root = norm2(half_gap, coupling);
    let denom = if half_gap >= 0.0 { half_gap + root } else { half_gap - root };
    let shift = diag[hi] - coupling * (coupling / denom);

    let mut x = diag[lo] - shift;
    let mut z = off[lo];
    for k in lo..hi {
        // Rotation Q = [c s; −s c] with Q·(x, z)ᵀ = (r, 0)ᵀ.
        let r = norm2(x, z);
        let (c, s) = if r == 0.0 {
            (1.0, 0.0)
        } else {
            let inv = 1.0 / r;
            (x * inv, z * inv)
        };
        if k > lo {
            // Eliminates the bulge at (k+1, k−1).
            off[k - 1] = r;
        }
        let a = diag[k];
        let b = off[k];
        let d = diag[k + 1];
        let cs = c * s;
        let (cc, ss) = (c * c, s * s);
        diag[k] = cc * a + 2.0 * cs * b + ss * d;
        diag[k + 1] = ss * a - 2.0 * cs * b + cc * d;
        off[k] = cs * (d - a) + (cc - ss) * b;
        if k + 1 < hi {
            let f = off[k + 1];
            z = s * f; // new bulge at (k+2, k)
            off[k + 1] = c * f;
            x = off[k];
        }
    }
}

/// `√(x² + z²)`: a plain square root when the sum of squares is safely in range, `hypot`
/// (slow, but immune to overflow and underflow) otherwise.
#[inline]
fn norm2(x: f64, z: f64) -> f64 {
    let sum = x * x + z * z;
    if sum.is_normal() && sum < 1e300 {
        sum.sqrt()
    } else {
        x.hypot(z)
    }
}

/// Dot product with a fixed summation order (also used by the Chen estimator).
#[inline]
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    // Four independent partial sums: lets the compiler keep several multiply-adds in flight
    // while the summation order stays fixed (deterministic).
    let mut acc = [0.0f64; 4];
    let mut ca = a.chunks_exact(4);
    let mut cb = b.chunks_exact(4);
    for (x, y) in (&mut ca).zip(&mut cb) {
        acc[0] += x[0] * y[0];
        acc[1] += x[1] * y[1];
        acc[2] += x[2] * y[2];
        acc[3] += x[3] * y[3];
    }
    let mut tail = 0.0;
    for (x, y) in ca.remainder().iter().zip(cb.remainder()) {
        tail += x * y;
    }
    (acc[0] + acc[2]) + (acc[1] + acc[3]) + tail
}


#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    fn toeplitz_2_minus1(n: usize) -> Vec<f64> {
        let mut a = vec![0.0; n * n];
        for i in 0..n {
            a[i * n + i] = 2.0;
            if i + 1 < n {
                a[i * n + i + 1] = -1.0;
                a[(i + 1) * n + i] = -1.0;
            }
        }
        a
    }

    #[test]
    fn tridiagonal_toeplitz_known_spectrum() {
        for n in [1usize, 2, 3, 7, 16, 64, 100] {
            let eig = symmetric_eigenvalues(&toeplitz_2_minus1(n), n).unwrap();
            let mut expect: Vec<f64> = (1..=n)
                .map(|k| 2.0 - 2.0 * (k as f64 * std::f64::consts::PI / (n as f64 + 1.0)).cos())
                .collect();
            expect.sort_by(f64::total_cmp);
            for (got, want) in eig.iter().zip(&expect) {
                assert!((got - want).abs() < 1e-12, "n={n}: {got} vs {want}");
            }
        }
    }

    #[test]
    fn random_symmetric_trace_and_frobenius() {
        let mut rng = Pcg64Mcg::seed_from_u64(0x5eed_1234);
        for n in [2usize, 5, 17, 64] {
            let mut a = vec![0.0; n * n];
            for i in 0..n {
                for j in 0..=i {
                    let v: f64 = rng.random_range(-1.0..1.0);
                    a[i * n + j] = v;
                    a[j * n + i] = v;
                }
            }
            let trace: f64 = (0..n).map(|i| a[i * n + i]).sum();
            let frob2: f64 = a.iter().map(|v| v * v).sum();
            // trace(A²) also equals Σλ², and trace(A³) = Σλ³ is a further check.
            let mut cube_trace = 0.0;
            for i in 0..n {
                for j in 0..n {
                    for k in 0..n {
                        cube_trace += a[i * n + j] * a[j * n + k] * a[k * n + i];
                    }
                }
            }
            let eig = symmetric_eigenvalues(&a, n).unwrap();
            assert!(eig.windows(2).all(|w| w[0] <= w[1]));
            let s1: f64 = eig.iter().sum();
            let s2: f64 = eig.iter().map(|l| l * l).sum();
            let s3: f64 = eig.iter().map(|l| l * l * l).sum();
            assert!((s1 - trace).abs() < 1e-10 * n as f64, "trace n={n}");
            assert!((s2 - frob2).abs() < 1e-10 * frob2.max(1.0), "frobenius n={n}");
            assert!((s3 - cube_trace).abs() < 1e-9 * frob2.max(1.0), "trace(A^3) n={n}");
        }
    }

    #[test]
    fn diagonal_and_degenerate_matrices() {
        let eig = symmetric_eigenvalues(&[3.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 2.0], 3).unwrap();
        assert_eq!(eig, vec![-1.0, 2.0, 3.0]);
        let eig = symmetric_eigenvalues(&[0.0; 16], 4).unwrap();
        assert_eq!(eig, vec![0.0; 4]);
        // Rank one: all-ones 5×5 has eigenvalues {0 ×4, 5}.
        let eig = symmetric_eigenvalues(&[1.0; 25], 5).unwrap();
        assert!((eig[4] - 5.0).abs() < 1e-12);
        assert!(eig[..4].iter().all(|l| l.abs() < 1e-12));
        assert!(symmetric_eigenvalues(&[], 0).unwrap().is_empty());
    }

    #[test]
    fn bad_input_is_an_error() {
        assert!(matches!(
            symmetric_eigenvalues(&[1.0, 2.0, 3.0], 2),
            Err(NoiseError::InvalidParameter { .. })
        ));
        assert!(matches!(
            symmetric_eigenvalues(&[1.0, f64::NAN, f64::NAN, 1.0], 2),
            Err(NoiseError::InvalidParameter { .. })
        ));
    }
}
