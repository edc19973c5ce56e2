//! The 2D FFT used by the screens, the KL covariance and the science PSF.

use std::ops::Range;

use rustfft::Fft;
use rustfft::num_complex::Complex;

/// In-place 2D FFT of an `n × n` row-major buffer: the rows in `rows` (the others must be zero
/// or are left as they are), then every column.
pub(crate) fn fft2(fft: &dyn Fft<f64>, buf: &mut [Complex<f64>], n: usize, rows: Range<usize>) {
    fft.process(&mut buf[rows.start * n..rows.end * n]);
    let mut col = vec![Complex::new(0.0, 0.0); n];
    for j in 0..n {
        for i in 0..n {
            col[i] = buf[i * n + j];
        }
        fft.process(&mut col);
        for i in 0..n {
            buf[i * n + j] = col[i];
        }
    }
}
