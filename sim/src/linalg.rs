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
        let mut g = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..=i {
                let (ri, rj) = (&at[i * rows..(i + 1) * rows], &at[j * rows..(j + 1) * rows]);
                g[i * n + j] = ri.iter().zip(rj).map(|(x, y)| x * y).sum();
            }
        }
        let chol = Cholesky::new(&g, n)?;
        Ok(LeastSquares {
            rows,
            cols,
            at,
            chol,
        })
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
#[derive(Clone, Debug)]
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
        for i in 0..n {
            for j in 0..=i {
                let mut s = a[i * n + j];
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
        Ok(Cholesky { n, l })
    }

    /// Order of the matrix.
    pub fn n(&self) -> usize {
        self.n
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

#[cfg(test)]
mod tests {
    use super::*;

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
