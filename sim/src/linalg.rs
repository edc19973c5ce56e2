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
    /// Lower Cholesky factor of AᵀA, row-major.
    chol: Vec<f64>,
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
        let mut l = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..=i {
                let mut s = g[i * n + j];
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
        Ok(LeastSquares {
            rows,
            cols,
            at,
            chol: l,
        })
    }

    /// Unknowns.
    pub fn cols(&self) -> usize {
        self.cols
    }

    /// `x = pinv(A) b` (`b` has `rows` values).
    #[allow(clippy::needless_range_loop)] // triangular solves read clearer with indices
    pub fn solve(&self, b: &[f64]) -> Vec<f64> {
        let (n, m) = (self.cols, self.rows);
        let mut y: Vec<f64> = (0..n)
            .map(|i| {
                self.at[i * m..(i + 1) * m]
                    .iter()
                    .zip(b)
                    .map(|(x, y)| x * y)
                    .sum()
            })
            .collect();
        for i in 0..n {
            let mut v = y[i];
            for k in 0..i {
                v -= self.chol[i * n + k] * y[k];
            }
            y[i] = v / self.chol[i * n + i];
        }
        for i in (0..n).rev() {
            let mut v = y[i];
            for k in i + 1..n {
                v -= self.chol[k * n + i] * y[k];
            }
            y[i] = v / self.chol[i * n + i];
        }
        y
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
}
