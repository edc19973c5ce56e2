//! Small dense linear algebra: least squares through the normal equations.

/// Errors of the linear algebra.
#[derive(Debug, thiserror::Error)]
pub enum LinalgError {
    /// Dimensions do not fit.
    #[error("matrix of {len} values is not {rows}x{cols}")]
    Shape {
        /// Values given.
        len: usize,
        /// Rows.
        rows: usize,
        /// Columns.
        cols: usize,
    },
    /// The columns are not independent.
    #[error("columns are not linearly independent (pivot {0})")]
    Singular(usize),
}

/// The least-squares solution `x = pinv(A) b` of a full-column-rank `A` (`rows × cols`), via
/// the Cholesky factor of `AᵀA` (for the well-conditioned interaction matrices of KL modes).
#[derive(Clone, Debug)]
pub struct LeastSquares {
    rows: usize,
    cols: usize,
    /// Aᵀ, `cols × rows` row-major.
    at: Vec<f64>,
    /// Cholesky factor of AᵀA.
    chol: Cholesky,
}

impl LeastSquares {
    /// Factor `a` (`rows × cols`, row-major).
    pub fn new(a: &[f64], rows: usize, cols: usize) -> Result<Self, LinalgError> {
        Self::new_from(a, rows, cols, None)
    }

    /// [`LeastSquares::new`] with the Cholesky factor of `AᵀA` known for the first columns
    /// (`known`, of any order: e.g. from a matrix with more or fewer columns whose first
    /// columns are these): its leading rows are taken and only the rows beyond it computed.
    /// The factor is row by row (row `i` reads only rows `≤ i` and the Gram entries of
    /// columns `≤ i`), so the result is bit-identical to [`LeastSquares::new`] — provided
    /// `known` is the factor of the same first columns, which the caller vouches for.
    pub fn new_from(
        a: &[f64],
        rows: usize,
        cols: usize,
        known: Option<&Cholesky>,
    ) -> Result<Self, LinalgError> {
        if a.len() != rows * cols || cols == 0 {
            return Err(LinalgError::Shape {
                len: a.len(),
                rows,
                cols,
            });
        }
        let mut at = vec![0.0; rows * cols];
        for i in 0..rows {
            for j in 0..cols {
                at[j * rows + i] = a[i * cols + j];
            }
        }
        let n = cols;
        let mut l = vec![0.0; n * n];
        let from = known.map_or(0, |c| c.n.min(n));
        if let Some(c) = known {
            for i in 0..from {
                l[i * n..i * n + i + 1].copy_from_slice(&c.l[i * c.n..i * c.n + i + 1]);
            }
        }
        let gram = |i: usize, j: usize| -> f64 {
            let (ri, rj) = (&at[i * rows..(i + 1) * rows], &at[j * rows..(j + 1) * rows]);
            ri.iter().zip(rj).map(|(x, y)| x * y).sum()
        };
        factor_rows(&mut l, n, from, gram)?;
        Ok(LeastSquares {
            rows,
            cols,
            at,
            chol: Cholesky { n, l },
        })
    }

    /// The Cholesky factor of `AᵀA` (e.g. to keep for [`LeastSquares::new_from`]).
    pub fn factor(&self) -> &Cholesky {
        &self.chol
    }

    /// Unknowns.
    pub fn cols(&self) -> usize {
        self.cols
    }

    /// `x = pinv(A) b` (`b` has `rows` values).
    pub fn solve(&self, b: &[f64]) -> Vec<f64> {
        let m = self.rows;
        let mut y: Vec<f64> = (0..self.cols)
            .map(|i| {
                self.at[i * m..(i + 1) * m]
                    .iter()
                    .zip(b)
                    .map(|(x, y)| x * y)
                    .sum()
            })
            .collect();
        self.chol.solve_in_place(&mut y);
        y
    }
}

/// The Cholesky factor `L Lᵀ = A` of a symmetric positive-definite `n × n` matrix (only its
/// lower triangle is read), for solves and the inverse of Fisher informations and normal
/// equations.
#[derive(Clone, Debug, PartialEq)]
pub struct Cholesky {
    n: usize,
    /// Lower factor, row-major.
    l: Vec<f64>,
}

impl Cholesky {
    /// Factor `a` (`n × n`, row-major; the lower triangle is used).
    pub fn new(a: &[f64], n: usize) -> Result<Self, LinalgError> {
        if a.len() != n * n || n == 0 {
            return Err(LinalgError::Shape {
                len: a.len(),
                rows: n,
                cols: n,
            });
        }
        let mut l = vec![0.0; n * n];
        factor_rows(&mut l, n, 0, |i, j| a[i * n + j])?;
        Ok(Cholesky { n, l })
    }

    /// Order of the matrix.
    pub fn n(&self) -> usize {
        self.n
    }

    /// A factor from its lower triangle, packed row by row (`n (n + 1) / 2` values: row `i`
    /// holds columns `0..=i`), as [`Cholesky::packed_lower`] gives it; None when the length is
    /// not that of an order-`n` triangle or a diagonal value is not positive and finite.
    pub fn from_packed_lower(packed: &[f64], n: usize) -> Option<Self> {
        if n == 0 || packed.len() != n * (n + 1) / 2 {
            return None;
        }
        let mut l = vec![0.0; n * n];
        let mut k = 0;
        for i in 0..n {
            l[i * n..i * n + i + 1].copy_from_slice(&packed[k..k + i + 1]);
            k += i + 1;
            let d = l[i * n + i];
            if !(d.is_finite() && d > 0.0) {
                return None;
            }
        }
        Some(Cholesky { n, l })
    }

    /// The lower triangle packed row by row (see [`Cholesky::from_packed_lower`]).
    pub fn packed_lower(&self) -> Vec<f64> {
        let n = self.n;
        (0..n)
            .flat_map(|i| self.l[i * n..i * n + i + 1].iter().copied())
            .collect()
    }

    /// Overwrite `b` (`n` values) with `A⁻¹ b`.
    #[allow(clippy::needless_range_loop)] // triangular solves read clearer with indices
    pub fn solve_in_place(&self, y: &mut [f64]) {
        let n = self.n;
        for i in 0..n {
            let mut v = y[i];
            for k in 0..i {
                v -= self.l[i * n + k] * y[k];
            }
            y[i] = v / self.l[i * n + i];
        }
        for i in (0..n).rev() {
            let mut v = y[i];
            for k in i + 1..n {
                v -= self.l[k * n + i] * y[k];
            }
            y[i] = v / self.l[i * n + i];
        }
    }

    /// `A⁻¹`, `n × n` row-major.
    pub fn inverse(&self) -> Vec<f64> {
        let n = self.n;
        let mut inv = vec![0.0; n * n];
        let mut e = vec![0.0; n];
        for j in 0..n {
            e.iter_mut().for_each(|x| *x = 0.0);
            e[j] = 1.0;
            self.solve_in_place(&mut e);
            for i in 0..n {
                inv[i * n + j] = e[i];
            }
        }
        inv
    }

    /// The diagonal of `A⁻¹`.
    pub fn inverse_diagonal(&self) -> Vec<f64> {
        let n = self.n;
        let inv = self.inverse();
        (0..n).map(|i| inv[i * n + i]).collect()
    }
}

/// Rows `from..n` of the lower Cholesky factor `l` (`n × n`, row-major; rows `< from` already
/// filled) of the matrix with lower-triangle entries `a(i, j)`, row by row.
fn factor_rows(
    l: &mut [f64],
    n: usize,
    from: usize,
    a: impl Fn(usize, usize) -> f64,
) -> Result<(), LinalgError> {
    for i in from..n {
        for j in 0..=i {
            let mut s = a(i, j);
            for k in 0..j {
                s -= l[i * n + k] * l[j * n + k];
            }
            if i == j {
                if s <= 0.0 || !s.is_finite() {
                    return Err(LinalgError::Singular(i));
                }
                l[i * n + i] = s.sqrt();
            } else {
                l[i * n + j] = s / l[j * n + j];
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_known_leading_factor_gives_the_same_bits_as_a_fresh_one() {
        // 9 × 6, fixed pseudo-random entries
        let (rows, cols) = (9, 6);
        let a: Vec<f64> = (0..rows * cols)
            .map(|k| ((k * 7919 % 101) as f64 - 50.0) / 17.0)
            .collect();
        let first = |n: usize| -> Vec<f64> {
            (0..rows)
                .flat_map(|i| a[i * cols..i * cols + n].to_vec())
                .collect()
        };
        let bits = |c: &Cholesky| c.l.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let full = LeastSquares::new(&a, rows, cols).unwrap();
        for known_n in 1..=cols {
            let known = LeastSquares::new(&first(known_n), rows, known_n).unwrap();
            let packed = Cholesky::from_packed_lower(&known.factor().packed_lower(), known_n);
            let known = packed.expect("a factor");
            for n in 1..=cols {
                let fresh = LeastSquares::new(&first(n), rows, n).unwrap();
                let from = LeastSquares::new_from(&first(n), rows, n, Some(&known)).unwrap();
                assert_eq!(
                    bits(fresh.factor()),
                    bits(from.factor()),
                    "known {known_n}, n {n}"
                );
            }
        }
        assert_eq!(bits(full.factor()).len(), cols * cols);
        assert!(Cholesky::from_packed_lower(&[1.0, 2.0], 2).is_none());
        assert!(Cholesky::from_packed_lower(&[1.0, 2.0, -1.0], 2).is_none());
    }

    #[test]
    fn recovers_an_exact_solution_and_rejects_dependent_columns() {
        let a = [1.0, 2.0, 0.0, 1.0, 3.0, -1.0, 2.0, 0.5]; // 4 x 2
        let x = [0.7, -1.3];
        let b: Vec<f64> = (0..4)
            .map(|i| a[2 * i] * x[0] + a[2 * i + 1] * x[1])
            .collect();
        let ls = LeastSquares::new(&a, 4, 2).unwrap();
        let got = ls.solve(&b);
        assert!((got[0] - x[0]).abs() < 1e-12 && (got[1] - x[1]).abs() < 1e-12);
        assert!(LeastSquares::new(&[1.0, 2.0, 2.0, 4.0], 2, 2).is_err());
        assert!(LeastSquares::new(&[1.0; 3], 2, 2).is_err());
    }

    #[test]
    fn cholesky_inverse_of_a_known_matrix() {
        // [[4, 2], [2, 3]]⁻¹ = [[3, −2], [−2, 4]] / 8
        let c = Cholesky::new(&[4.0, 2.0, 2.0, 3.0], 2).unwrap();
        let inv = c.inverse();
        let want = [3.0 / 8.0, -0.25, -0.25, 0.5];
        assert!(
            inv.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-14),
            "{inv:?}"
        );
        assert_eq!(c.inverse_diagonal().len(), 2);
        let mut b = vec![1.0, 1.0];
        c.solve_in_place(&mut b);
        assert!((b[0] - 0.125).abs() < 1e-14 && (b[1] - 0.25).abs() < 1e-14);
        assert!(Cholesky::new(&[1.0, 2.0, 2.0, 1.0], 2).is_err());
    }
}
