//! Eigenvalues of small dense real symmetric matrices.
//!
//! Two stages, eigenvalues only (no eigenvectors are accumulated):
//!
//! 1. [`tridiagonalize`]: Householder reflections `H = I − β v vᵀ` reduce the matrix to a
//!    similar symmetric tridiagonal one, column by column.
//! 2. [`tridiagonal_eigenvalues`]: implicit QL steps with the Wilkinson shift in their
//!    root-free (Pal–Walker–Kahan) form, which works on the squared off-diagonal and needs no
//!    square root per rotation, with deflation of negligible off-diagonal entries.
//!
//! The cost is about `4n³/3` flops for the reduction (only the lower triangle is updated)
//! plus `O(n²)` for the QL stage; for the two 32×32 blocks of an 8×8-patch Chen covariance this
//! is about 50 µs. The QL stage is bound by the latency of its divisions, so two independent
//! problems ([`symmetric_eigenvalues_pair_in_place`]) run their rotations interleaved, which
//! almost halves its time. Everything is sequential and in a fixed order per problem, so
//! results are bit-for-bit reproducible (and equal to the one-problem path).

use crate::error::NoiseError;

/// Implicit QL steps allowed per eigenvalue before [`NoiseError::NoConvergence`] is returned.
/// Wilkinson-shifted QL needs about two per eigenvalue in practice.
const STEPS_PER_EIGENVALUE: usize = 30;

/// All eigenvalues of the symmetric `n × n` matrix stored row-major in `matrix`, in ascending
/// order.
///
/// Only the lower triangle (`j ≤ i`) is read; the matrix is assumed symmetric. The input is
/// left untouched; see [`symmetric_eigenvalues_in_place`] to avoid the copy.
///
/// # Errors
/// [`NoiseError::InvalidParameter`] when `matrix.len() != n * n` or an entry is not finite,
/// [`NoiseError::NoConvergence`] if the QL iteration stalls (not observed on finite input).
pub fn symmetric_eigenvalues(matrix: &[f64], n: usize) -> Result<Vec<f64>, NoiseError> {
    let mut work = matrix.to_vec();
    symmetric_eigenvalues_in_place(&mut work, n)
}

/// Same as [`symmetric_eigenvalues`], but uses `matrix` as workspace (its contents are
/// destroyed).
///
/// # Errors
/// As [`symmetric_eigenvalues`].
pub fn symmetric_eigenvalues_in_place(
    matrix: &mut [f64],
    n: usize,
) -> Result<Vec<f64>, NoiseError> {
    check_square(matrix, n)?;
    let (mut diag, mut off) = tridiagonalize(matrix, n)?;
    tridiagonal_eigenvalues(&mut diag, &mut off)?;
    Ok(diag)
}

fn check_square(matrix: &[f64], n: usize) -> Result<(), NoiseError> {
    if Some(matrix.len()) != n.checked_mul(n) {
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
    let (mut diag, mut off) = (Vec::new(), Vec::new());
    tridiagonalize_into(
        matrix,
        n,
        &mut diag,
        &mut off,
        &mut Vec::new(),
        &mut Vec::new(),
    )?;
    Ok((diag, off))
}

/// [`tridiagonalize`] into `diag` and `off`, with `v` and `w` as the reflector workspace: every
/// buffer is reused (no allocation when its capacity suffices). Same arithmetic in the same
/// order.
fn tridiagonalize_into(
    matrix: &mut [f64],
    n: usize,
    diag: &mut Vec<f64>,
    off: &mut Vec<f64>,
    v: &mut Vec<f64>,
    w: &mut Vec<f64>,
) -> Result<(), NoiseError> {
    check_square(matrix, n)?;
    diag.clear();
    off.clear();
    if n == 0 {
        return Ok(());
    }
    // Only the lower triangle (j ≤ i) is read and updated from here on.
    off.resize(n - 1, 0.0);
    v.clear();
    v.resize(n, 0.0);
    w.clear();
    w.resize(n, 0.0);
    for (k, off_k) in off.iter_mut().enumerate().take(n.saturating_sub(2)) {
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
            *off_k = x0;
            continue;
        }
        let norm = (x0 * x0 + tail).sqrt();
        // Reflect x onto alpha·e1 with the sign that avoids cancellation in v0 = x0 − alpha.
        let alpha = if x0 > 0.0 { -norm } else { norm };
        v[0] = x0 - alpha;
        let vtv = tail + v[0] * v[0];
        if !vtv.is_normal() {
            *off_k = x0;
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
        *off_k = alpha;
    }
    if n >= 2 {
        off[n - 2] = matrix[(n - 1) * n + (n - 2)];
    }
    diag.extend((0..n).map(|k| matrix[k * n + k]));
    Ok(())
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
    let Some(scale) = prepare_tridiagonal(diag, off)? else {
        return Ok(());
    };
    let n = diag.len();
    let result = root_free_ql(diag, &mut off[..n - 1]);
    finish_tridiagonal(diag, off, scale, result)
}

/// The spectra of two symmetric matrices (row-major, `na × na` and `nb × nb`, lower triangles
/// read, contents destroyed), each in ascending order: the same numbers as two calls of
/// [`symmetric_eigenvalues_in_place`], with the two QL iterations run side by side (each
/// problem's arithmetic unchanged; the independent chains overlap in the CPU).
///
/// # Errors
/// As [`symmetric_eigenvalues`], for either matrix.
pub fn symmetric_eigenvalues_pair_in_place(
    a: &mut [f64],
    na: usize,
    b: &mut [f64],
    nb: usize,
) -> Result<(Vec<f64>, Vec<f64>), NoiseError> {
    let mut scratch = EigenScratch::default();
    symmetric_eigenvalues_pair_with(a, na, b, nb, &mut scratch)?;
    let [da, db] = scratch.diag;
    Ok((da, db))
}

/// Reusable buffers of [`symmetric_eigenvalues_pair_with`]: they grow to the largest problems
/// seen and are then reused, so that repeated solves of the same sizes allocate nothing.
#[derive(Clone, Debug, Default)]
pub struct EigenScratch {
    /// Diagonal (then eigenvalues) of each problem.
    diag: [Vec<f64>; 2],
    /// Off-diagonal of each problem.
    off: [Vec<f64>; 2],
    /// Householder vector and its image.
    v: Vec<f64>,
    w: Vec<f64>,
}

/// [`symmetric_eigenvalues_pair_in_place`] with the buffers of `scratch`: the two spectra,
/// ascending, as slices into it (bit for bit the same numbers; no allocation once `scratch` has
/// seen problems of these sizes).
///
/// # Errors
/// As [`symmetric_eigenvalues`], for either matrix.
pub fn symmetric_eigenvalues_pair_with<'s>(
    a: &mut [f64],
    na: usize,
    b: &mut [f64],
    nb: usize,
    scratch: &'s mut EigenScratch,
) -> Result<(&'s [f64], &'s [f64]), NoiseError> {
    check_square(a, na)?;
    check_square(b, nb)?;
    let EigenScratch {
        diag: [da, db],
        off: [oa, ob],
        v,
        w,
    } = scratch;
    tridiagonalize_into(a, na, da, oa, v, w)?;
    tridiagonalize_into(b, nb, db, ob, v, w)?;
    let sa = prepare_tridiagonal(da, oa)?;
    let sb = prepare_tridiagonal(db, ob)?;
    match (sa, sb) {
        (Some(scale_a), Some(scale_b)) => {
            let result = root_free_ql_pair((da, &mut oa[..na - 1]), (db, &mut ob[..nb - 1]));
            finish_tridiagonal(da, oa, scale_a, result)?;
            finish_tridiagonal(db, ob, scale_b, Ok(()))?;
        }
        (Some(scale_a), None) => {
            let result = root_free_ql(da, &mut oa[..na - 1]);
            finish_tridiagonal(da, oa, scale_a, result)?;
        }
        (None, Some(scale_b)) => {
            let result = root_free_ql(db, &mut ob[..nb - 1]);
            finish_tridiagonal(db, ob, scale_b, result)?;
        }
        (None, None) => {}
    }
    Ok((da, db))
}

/// Check a tridiagonal problem and bring it to the form [`root_free_ql`] works on: scaled by a
/// power of two, off-diagonal squared. `None`: nothing to iterate (empty or all zero; the
/// result is already in place and `off` zeroed); `Some(scale)`: undo with
/// [`finish_tridiagonal`].
fn prepare_tridiagonal(diag: &mut [f64], off: &mut [f64]) -> Result<Option<f64>, NoiseError> {
    let n = diag.len();
    if n == 0 {
        return Ok(None);
    }
    if off.len() + 1 != n && off.len() != n {
        return Err(NoiseError::InvalidParameter {
            name: "off",
            reason: format!("has {} entries, expected {}", off.len(), n - 1),
        });
    }
    if diag
        .iter()
        .chain(off[..n - 1].iter())
        .any(|v| !v.is_finite())
    {
        return Err(NoiseError::InvalidParameter {
            name: "tridiagonal",
            reason: "entries must be finite".to_owned(),
        });
    }
    // Work on squared off-diagonals (the signs do not affect the spectrum), after scaling by
    // a power of two so that squaring can neither overflow nor underflow.
    let largest = diag
        .iter()
        .chain(off[..n - 1].iter())
        .fold(0.0f64, |m, v| m.max(v.abs()));
    if largest == 0.0 {
        off.iter_mut().for_each(|e| *e = 0.0);
        return Ok(None);
    }
    let exponent = (largest.log2().round() as i32).clamp(-1000, 1000);
    let scale = if (-100..=100).contains(&exponent) {
        1.0
    } else {
        2f64.powi(-exponent)
    };
    diag.iter_mut().for_each(|d| *d *= scale);
    for e in off[..n - 1].iter_mut() {
        let scaled = *e * scale;
        *e = scaled * scaled;
    }
    Ok(Some(scale))
}

/// Undo [`prepare_tridiagonal`] after the QL `result`: unscale, zero `off`, sort.
fn finish_tridiagonal(
    diag: &mut [f64],
    off: &mut [f64],
    scale: f64,
    result: Result<(), NoiseError>,
) -> Result<(), NoiseError> {
    if scale != 1.0 {
        diag.iter_mut().for_each(|d| *d /= scale);
    }
    off.iter_mut().for_each(|e| *e = 0.0);
    result?;
    diag.sort_unstable_by(f64::total_cmp);
    Ok(())
}

/// Root-free implicit QL iteration (the Pal–Walker–Kahan form) on the diagonal `d` and the
/// *squared* off-diagonal `e2`; leaves the eigenvalues, unsorted, in `d`.
///
/// Each sweep is one implicit QL step with a Wilkinson shift taken from the leading 2×2 block
/// of the unreduced block `[l, m]`, chased from the bottom up. Instead of the rotations'
/// cosine and sine it carries their squares `c`, `s` and `p = γ²/c`, with `γ` the running
/// shifted diagonal, so a rotation costs two divisions and no square root.
fn root_free_ql(d: &mut [f64], e2: &mut [f64]) -> Result<(), NoiseError> {
    let mut ql = Ql::new(d.len());
    while let Some(mut sweep) = ql.next_sweep(d, e2)? {
        while sweep.remaining() > 0 {
            sweep.rotate(d, e2);
        }
        sweep.finish(d, e2);
    }
    Ok(())
}

/// [`root_free_ql`] on two independent problems, their rotations interleaved one for one: a
/// rotation waits on two dependent divisions, so a single chain leaves the divider idle most
/// of the time. Each problem sees exactly the operations of [`root_free_ql`].
fn root_free_ql_pair(
    (da, ea): (&mut [f64], &mut [f64]),
    (db, eb): (&mut [f64], &mut [f64]),
) -> Result<(), NoiseError> {
    let (mut qa, mut qb) = (Ql::new(da.len()), Ql::new(db.len()));
    let mut sa = qa.next_sweep(da, ea)?;
    let mut sb = qb.next_sweep(db, eb)?;
    while let (Some(x), Some(y)) = (sa.as_mut(), sb.as_mut()) {
        for _ in 0..x.remaining().min(y.remaining()) {
            x.rotate(da, ea);
            y.rotate(db, eb);
        }
        if x.remaining() == 0 {
            x.finish(da, ea);
            sa = qa.next_sweep(da, ea)?;
        }
        if let Some(y) = sb.as_mut().filter(|y| y.remaining() == 0) {
            y.finish(db, eb);
            sb = qb.next_sweep(db, eb)?;
        }
    }
    // one problem is done: the other goes on alone
    for (q, s, d, e) in [(&mut qa, sa, da, ea), (&mut qb, sb, db, eb)] {
        let mut current = s;
        while let Some(mut sweep) = current {
            while sweep.remaining() > 0 {
                sweep.rotate(d, e);
            }
            sweep.finish(d, e);
            current = q.next_sweep(d, e)?;
        }
    }
    Ok(())
}

/// Progress of [`root_free_ql`] on one problem: the start `l` of the unreduced part and the
/// sweeps spent against the budget.
struct Ql {
    l: usize,
    steps: usize,
    budget: usize,
}

/// One QL sweep over the unreduced block `[l, m]`, rotation `i − 1` next.
#[derive(Clone, Copy)]
struct Sweep {
    l: usize,
    m: usize,
    i: usize,
    shift: f64,
    c: f64,
    s: f64,
    gamma: f64,
    p: f64,
}

impl Ql {
    fn new(n: usize) -> Self {
        Self {
            l: 0,
            steps: 0,
            budget: STEPS_PER_EIGENVALUE * n,
        }
    }

    /// Deflate the negligible off-diagonal entries and start the next sweep (`None`: every
    /// eigenvalue has converged).
    fn next_sweep(&mut self, d: &mut [f64], e2: &mut [f64]) -> Result<Option<Sweep>, NoiseError> {
        let n = d.len();
        let eps2 = f64::EPSILON * f64::EPSILON;
        let negligible = |d: &[f64], e2: &[f64], k: usize| {
            let scale = d[k].abs() + d[k + 1].abs();
            e2[k] <= eps2 * scale * scale
        };
        while self.l + 1 < n {
            let l = self.l;
            // m: end of the unreduced block starting at l.
            let mut m = l;
            while m + 1 < n && !negligible(d, e2, m) {
                m += 1;
            }
            if m == l {
                e2[l] = 0.0;
                self.l += 1;
                continue;
            }
            if m + 1 < n {
                e2[m] = 0.0;
            }
            if self.steps == self.budget {
                return Err(NoiseError::NoConvergence {
                    iterations: self.steps,
                });
            }
            self.steps += 1;

            // Wilkinson shift: eigenvalue of [[d_l, e_l], [e_l, d_{l+1}]] closer to d_l.
            let e_l = e2[l].sqrt();
            let g = (d[l + 1] - d[l]) / (2.0 * e_l);
            let root = norm2(g, 1.0);
            let shift = d[l] - e_l / (if g >= 0.0 { g + root } else { g - root });
            let gamma = d[m] - shift;
            return Ok(Some(Sweep {
                l,
                m,
                i: m,
                shift,
                c: 1.0,
                s: 0.0,
                gamma,
                p: gamma * gamma,
            }));
        }
        Ok(None)
    }
}

impl Sweep {
    /// Rotations left in this sweep.
    #[inline(always)]
    fn remaining(&self) -> usize {
        self.i - self.l
    }

    /// The next rotation, `i − 1`, chasing the bulge up.
    #[inline(always)]
    fn rotate(&mut self, d: &mut [f64], e2: &mut [f64]) {
        let i = self.i - 1;
        let bb = e2[i];
        let r = self.p + bb;
        if i + 1 != self.m {
            e2[i + 1] = self.s * r;
        }
        let old_c = self.c;
        let inv_r = 1.0 / r;
        self.c = self.p * inv_r;
        self.s = bb * inv_r;
        let old_gamma = self.gamma;
        let alpha = d[i];
        self.gamma = self.c * (alpha - self.shift) - self.s * old_gamma;
        d[i + 1] = old_gamma + (alpha - self.gamma);
        self.p = if self.c != 0.0 {
            self.gamma * self.gamma / self.c
        } else {
            old_c * bb
        };
        self.i = i;
    }

    /// Close the sweep at the top of its block.
    fn finish(&self, d: &mut [f64], e2: &mut [f64]) {
        e2[self.l] = self.s * self.p;
        d[self.l] = self.shift + self.gamma;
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

/// Dot product with a fixed summation order.
#[inline]
fn dot(a: &[f64], b: &[f64]) -> f64 {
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

    /// A symmetric `n × n` matrix with entries uniform in [−1, 1).
    fn random_symmetric(rng: &mut Pcg64Mcg, n: usize) -> Vec<f64> {
        let mut a = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..=i {
                let v: f64 = rng.random_range(-1.0..1.0);
                a[i * n + j] = v;
                a[j * n + i] = v;
            }
        }
        a
    }

    #[test]
    fn paired_problems_equal_two_single_ones_bit_for_bit() {
        let mut rng = Pcg64Mcg::seed_from_u64(0x9a12_u64);
        let mut random = |n: usize| random_symmetric(&mut rng, n);
        // equal and unequal sizes, empty, 1×1, all zero, huge scale (rescaled path)
        let mut cases: Vec<(Vec<f64>, usize, Vec<f64>, usize)> = Vec::new();
        for (na, nb) in [(32, 32), (32, 31), (5, 17), (0, 8), (8, 0), (1, 2), (3, 3)] {
            cases.push((random(na), na, random(nb), nb));
        }
        cases.push((vec![0.0; 16], 4, random(6), 6));
        cases.push((
            random(6).iter().map(|v| v * 1e200).collect(),
            6,
            vec![0.0; 9],
            3,
        ));
        for (a, na, b, nb) in cases {
            let single_a = symmetric_eigenvalues(&a, na).unwrap();
            let single_b = symmetric_eigenvalues(&b, nb).unwrap();
            let (mut wa, mut wb) = (a.clone(), b.clone());
            let (pa, pb) = symmetric_eigenvalues_pair_in_place(&mut wa, na, &mut wb, nb).unwrap();
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&pa), bits(&single_a), "sizes {na}, {nb}");
            assert_eq!(bits(&pb), bits(&single_b), "sizes {na}, {nb}");
        }
        // a bad matrix in either place is the same error as alone
        let mut bad = vec![f64::NAN; 4];
        assert!(symmetric_eigenvalues_pair_in_place(&mut random(3), 3, &mut bad, 2).is_err());
    }

    #[test]
    fn random_symmetric_trace_and_frobenius() {
        let mut rng = Pcg64Mcg::seed_from_u64(0x5eed_1234);
        for n in [2usize, 5, 17, 64] {
            let a = random_symmetric(&mut rng, n);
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
            assert!(
                (s2 - frob2).abs() < 1e-10 * frob2.max(1.0),
                "frobenius n={n}"
            );
            assert!(
                (s3 - cube_trace).abs() < 1e-9 * frob2.max(1.0),
                "trace(A^3) n={n}"
            );
        }
    }

    #[test]
    fn diagonal_and_degenerate_matrices() {
        let eig =
            symmetric_eigenvalues(&[3.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 2.0], 3).unwrap();
        assert_eq!(eig, vec![-1.0, 2.0, 3.0]);
        let eig = symmetric_eigenvalues(&[0.0; 16], 4).unwrap();
        assert_eq!(eig, vec![0.0; 4]);
        // Rank one: all-ones 5×5 has eigenvalues {0 ×4, 5}.
        let eig = symmetric_eigenvalues(&[1.0; 25], 5).unwrap();
        assert!((eig[4] - 5.0).abs() < 1e-12);
        assert!(eig[..4].iter().all(|l| l.abs() < 1e-12));
        assert!(symmetric_eigenvalues(&[], 0).unwrap().is_empty());
    }

    /// Random orthogonal similarity `Q D Qᵀ` of a diagonal matrix, Q a product of reflections.
    fn rotated_diagonal(values: &[f64], seed: u64) -> Vec<f64> {
        let n = values.len();
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let mut a = vec![0.0; n * n];
        for (i, v) in values.iter().enumerate() {
            a[i * n + i] = *v;
        }
        for _ in 0..3 {
            let u: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let uu: f64 = u.iter().map(|x| x * x).sum();
            // H = I − 2 u uᵀ / uᵀu;  A ← H A H.
            let h: Vec<f64> = (0..n * n)
                .map(|k| f64::from(u8::from(k / n == k % n)) - 2.0 * u[k / n] * u[k % n] / uu)
                .collect();
            let mut ha = vec![0.0; n * n];
            for i in 0..n {
                for k in 0..n {
                    for j in 0..n {
                        ha[i * n + j] += h[i * n + k] * a[k * n + j];
                    }
                }
            }
            a.fill(0.0);
            for i in 0..n {
                for k in 0..n {
                    for j in 0..n {
                        a[i * n + j] += ha[i * n + k] * h[k * n + j];
                    }
                }
            }
        }
        a
    }

    #[test]
    fn known_spectra_after_random_rotation() {
        let spectra: Vec<Vec<f64>> = vec![
            // Widely spread magnitudes.
            (0..20).map(|k| 10f64.powi(k - 10)).collect(),
            // A tight cluster plus outliers, like a noise floor under signal eigenvalues.
            (0..32)
                .map(|k| {
                    if k < 28 {
                        1.0 + 1e-9 * k as f64
                    } else {
                        50.0 * k as f64
                    }
                })
                .collect(),
            // Repeated eigenvalues and negatives.
            vec![-3.0, -3.0, 0.0, 0.0, 0.0, 2.0, 2.0, 7.5],
        ];
        for (s, spectrum) in spectra.iter().enumerate() {
            let a = rotated_diagonal(spectrum, 40 + s as u64);
            let eig = symmetric_eigenvalues(&a, spectrum.len()).unwrap();
            let mut want = spectrum.clone();
            want.sort_by(f64::total_cmp);
            let norm = want.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            for (got, want) in eig.iter().zip(&want) {
                assert!(
                    (got - want).abs() < 1e-12 * norm,
                    "spectrum {s}: {got} vs {want}"
                );
            }
        }
    }

    #[test]
    fn only_the_lower_triangle_is_read() {
        let n = 6;
        let mut a = toeplitz_2_minus1(n);
        let clean = symmetric_eigenvalues(&a, n).unwrap();
        for i in 0..n {
            for j in i + 1..n {
                a[i * n + j] = 1e3 * (i + 2 * j) as f64;
            }
        }
        assert_eq!(symmetric_eigenvalues(&a, n).unwrap(), clean);
    }

    #[test]
    fn extreme_scales_do_not_overflow() {
        for scale in [1e-300, 1e-200, 1e200, 1e300] {
            let n = 10;
            let mut diag = vec![2.0 * scale; n];
            let mut off = vec![-scale; n - 1];
            tridiagonal_eigenvalues(&mut diag, &mut off).unwrap();
            for (k, got) in diag.iter().enumerate() {
                let want = scale
                    * (2.0
                        - 2.0 * ((k + 1) as f64 * std::f64::consts::PI / (n as f64 + 1.0)).cos());
                assert!(
                    (got - want).abs() <= 1e-12 * 4.0 * scale,
                    "scale {scale}: {got} vs {want}"
                );
            }
            assert!(off.iter().all(|&e| e == 0.0));
        }
        assert!(tridiagonal_eigenvalues(&mut [1.0, 2.0], &mut []).is_err());
        let mut one = [4.0];
        tridiagonal_eigenvalues(&mut one, &mut []).unwrap();
        assert_eq!(one, [4.0]);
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
