//! Internal helpers: a contiguous `f64` image, validation, one Haar level and the median.

use ndarray::ArrayView2;

use crate::error::NoiseError;

/// Gaussian MAD constant: `median(|X|) = 0.6745 σ` for `X ~ N(0, σ²)`.
pub(crate) const MAD_CONSTANT: f64 = 0.6745;

/// A dense row-major `f64` image.
#[derive(Clone, Debug, Default)]
pub(crate) struct Plane {
    pub(crate) rows: usize,
    pub(crate) cols: usize,
    pub(crate) data: Vec<f64>,
}

impl Plane {
    /// Copy a frame into a contiguous `f64` buffer, rejecting non-finite pixels.
    #[cfg(test)]
    pub(crate) fn from_frame(frame: ArrayView2<'_, f32>) -> Result<Self, NoiseError> {
        let mut plane = Self::default();
        plane.fill_from_frame(frame)?;
        Ok(plane)
    }

    /// [`Plane::from_frame`] into this plane, reusing its buffer (no allocation when its
    /// capacity suffices). On an error the contents are unspecified.
    pub(crate) fn fill_from_frame(&mut self, frame: ArrayView2<'_, f32>) -> Result<(), NoiseError> {
        let (rows, cols) = frame.dim();
        self.rows = rows;
        self.cols = cols;
        let data = &mut self.data;
        data.clear();
        data.reserve(rows * cols);
        for (row, line) in frame.outer_iter().enumerate() {
            for (col, &value) in line.iter().enumerate() {
                if !value.is_finite() {
                    return Err(NoiseError::NonFinite { row, col, value });
                }
                data.push(f64::from(value));
            }
        }
        Ok(())
    }

    /// Row `r` as a slice.
    #[inline]
    pub(crate) fn row(&self, r: usize) -> &[f64] {
        &self.data[r * self.cols..(r + 1) * self.cols]
    }

    /// One level of the orthonormal 2-D Haar transform.
    ///
    /// Over each 2×2 block `[a b; c d]` (an odd last row/column is dropped) this returns the
    /// approximation `(a + b + c + d) / 2` as a new plane and the diagonal detail band
    /// `(a − b − c + d) / 2` as a flat vector. Both bands keep the white-noise σ of the input.
    /// Needs at least 2×2 pixels (checked by the callers).
    #[cfg(test)]
    pub(crate) fn haar_level(&self) -> (Plane, Vec<f64>) {
        let mut approx = Plane::default();
        let mut diag = Vec::new();
        self.haar_level_into(&mut approx, &mut diag);
        (approx, diag)
    }

    /// [`Plane::haar_level`] into `approx` and `diag`, reusing their buffers.
    pub(crate) fn haar_level_into(&self, approx: &mut Plane, diag: &mut Vec<f64>) {
        let rows = self.rows / 2;
        let cols = self.cols / 2;
        approx.rows = rows;
        approx.cols = cols;
        let out = &mut approx.data;
        out.clear();
        out.reserve(rows * cols);
        diag.clear();
        diag.reserve(rows * cols);
        for r in 0..rows {
            let top = self.row(2 * r);
            let bottom = self.row(2 * r + 1);
            // `chunks_exact(2)` drops an odd last column.
            for (t, b) in top.chunks_exact(2).zip(bottom.chunks_exact(2)) {
                let (a, bb, c, d) = (t[0], t[1], b[0], b[1]);
                out.push(0.5 * (a + bb + c + d));
                diag.push(0.5 * (a - bb - c + d));
            }
        }
    }
}

/// Diagonal Haar detail band computed straight from a frame view (no intermediate copy).
///
/// Validates every pixel that enters the band *and* the dropped odd row/column, so that a
/// non-finite pixel anywhere is reported with its position.
#[cfg(test)]
pub(crate) fn haar_diagonal_of_frame(frame: ArrayView2<'_, f32>) -> Result<Vec<f64>, NoiseError> {
    let mut diag = Vec::new();
    haar_diagonal_of_frame_into(frame, &mut diag)?;
    Ok(diag)
}

/// [`haar_diagonal_of_frame`] into `diag`, reusing its buffer (contents unspecified on an
/// error).
pub(crate) fn haar_diagonal_of_frame_into(
    frame: ArrayView2<'_, f32>,
    diag: &mut Vec<f64>,
) -> Result<(), NoiseError> {
    let (rows, cols) = frame.dim();
    for (row, line) in frame.outer_iter().enumerate() {
        for (col, &value) in line.iter().enumerate() {
            if !value.is_finite() {
                return Err(NoiseError::NonFinite { row, col, value });
            }
        }
    }
    let (hr, hc) = (rows / 2, cols / 2);
    diag.clear();
    diag.reserve(hr * hc);
    for r in 0..hr {
        let top = frame.row(2 * r);
        let bottom = frame.row(2 * r + 1);
        for c in 0..hc {
            let a = f64::from(top[2 * c]);
            let b = f64::from(top[2 * c + 1]);
            let cc = f64::from(bottom[2 * c]);
            let d = f64::from(bottom[2 * c + 1]);
            diag.push(0.5 * (a - b - cc + d));
        }
    }
    Ok(())
}

/// `median(|x|) / 0.6745` of a detail band, which it overwrites (absolute values, reordered).
/// Empty input gives 0.
pub(crate) fn mad_of_band_in_place(band: &mut [f64]) -> f64 {
    for v in band.iter_mut() {
        *v = v.abs();
    }
    median_in_place(band) / MAD_CONSTANT
}

/// Median (mean of the two central values for even lengths); 0 for an empty slice.
/// Reorders the slice. Deterministic: uses a total order on `f64`.
pub(crate) fn median_in_place(values: &mut [f64]) -> f64 {
    let n = values.len();
    if n == 0 {
        return 0.0;
    }
    let mid = n / 2;
    let (lower, upper, _) = values.select_nth_unstable_by(mid, f64::total_cmp);
    let upper = *upper;
    if n % 2 == 1 {
        upper
    } else {
        let lower_max = lower.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        0.5 * (lower_max + upper)
    }
}

/// Reject frames smaller than `min × min`.
pub(crate) fn require_size(rows: usize, cols: usize, min: usize) -> Result<(), NoiseError> {
    if rows < min || cols < min {
        Err(NoiseError::FrameTooSmall { rows, cols, min })
    } else {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    #[test]
    fn median_odd_even_empty() {
        assert_eq!(median_in_place(&mut []), 0.0);
        assert_eq!(median_in_place(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median_in_place(&mut [4.0, 1.0, 3.0, 2.0]), 2.5);
    }

    #[test]
    fn haar_bands_of_a_block() {
        let f = array![[1.0f32, 2.0, 9.0], [3.0, 4.0, 9.0], [9.0, 9.0, 9.0]];
        let p = Plane::from_frame(f.view()).unwrap();
        let (a, d) = p.haar_level();
        assert_eq!((a.rows, a.cols), (1, 1));
        assert_eq!(a.data, vec![5.0]);
        assert_eq!(d, vec![0.0]);
        assert_eq!(haar_diagonal_of_frame(f.view()).unwrap(), vec![0.0]);
        let g = array![[1.0f32, 0.0], [0.0, 1.0]];
        assert_eq!(haar_diagonal_of_frame(g.view()).unwrap(), vec![1.0]);
    }
}
