//! Karhunen–Loève modes of the DM from von Kármán statistics (double diagonalisation).
//!
//! With `F` the pupil-masked influence functions (pupil pixels × actuators), `G = FᵀF` and `B`
//! the von Kármán covariance of the OPD between pupil pixels (applied to each influence function
//! as a circular convolution on a grid twice the pupil, by FFT), the modes are
//! `M2C = W·V`: `W = U·S^{-1/2}` whitens `G = U S Uᵀ` (so the mode OPDs `F·W·V` are orthonormal
//! over the pupil), piston is projected out, and `V` diagonalises the whitened covariance
//! `Wᵀ(FᵀBF)W`, eigenvalues in decreasing order. Each mode is scaled to 1 m RMS OPD over the pupil
//! (the convention of OOPAO's `M2C_KL`). All decompositions run sequentially, so the modes do not
//! depend on the thread count.

use faer::linalg::evd::{self, ComputeEigenvectors};
use faer::{Mat, Par};
use rustfft::FftPlanner;
use rustfft::num_complex::Complex;

use super::atmosphere::{bessel_k, gamma};
use super::dm::Dm;
use super::telescope::TelescopeConfig;

/// Eigen-decomposition of a symmetric `n × n` matrix (row-major): eigenvalues ascending and the
/// eigenvectors as the columns of a row-major matrix.
pub fn symmetric_eigen(a: &[f64], n: usize) -> Result<(Vec<f64>, Vec<f64>), String> {
    let m = Mat::<f64>::from_fn(n, n, |i, j| a[i * n + j]);
    let mut s = faer::diag::Diag::<f64>::zeros(n);
    let mut u = Mat::<f64>::zeros(n, n);
    let par = Par::Seq;
    let req =
        evd::self_adjoint_evd_scratch::<f64>(n, ComputeEigenvectors::Yes, par, Default::default());
    let mut buf = faer::dyn_stack::MemBuffer::new(req);
    let stack = faer::dyn_stack::MemStack::new(&mut buf);
    evd::self_adjoint_evd(
        m.as_ref(),
        s.as_mut(),
        Some(u.as_mut()),
        par,
        stack,
        Default::default(),
    )
    .map_err(|e| format!("{e:?}"))?;
    let vals = (0..n).map(|i| s[i]).collect();
    let vecs = (0..n * n).map(|k| u[(k / n, k % n)]).collect();
    Ok((vals, vecs))
}

/// Von Kármán OPD covariance (arbitrary overall scale) at separation r (m).
fn covariance(r: f64, l0: f64) -> f64 {
    let x = 2.0 * std::f64::consts::PI * r / l0;
    if x < 1e-8 {
        gamma(5.0 / 6.0) / 2f64.powf(1.0 / 6.0)
    } else {
        x.powf(5.0 / 6.0) * bessel_k(5.0 / 6.0, x)
    }
}

/// KL modes-to-commands `[actuators][modes]` (row-major) and the number of modes
/// (actuators − 1: piston removed).
pub fn kl_modes(dm: &Dm, tel: &TelescopeConfig, l0: f64) -> Result<(Vec<f64>, usize), String> {
    let na = dm.n_actuators();
    let px = dm.pupil_pixels();
    let np = px.len();
    let res = tel.resolution;
    let f = dm.influence(); // [pixel][actuator]
    // G = FᵀF
    let mut g = vec![0.0; na * na];
    for row in f.chunks_exact(na) {
        for i in 0..na {
            let ri = row[i];
            if ri == 0.0 {
                continue;
            }
            for j in 0..=i {
                g[i * na + j] += ri * row[j];
            }
        }
    }
    // B·F by FFT convolution on a 2·res grid
    let m = 2 * res;
    let dx = tel.pixel();
    let table: Vec<f64> = {
        // covariance at every lag of the grid (periodic indexing of lags)
        let mut t = vec![0.0; m * m];
        let mut cache = std::collections::HashMap::new();
        for i in 0..m {
            let di = if i < m / 2 { i } else { m - i };
            for j in 0..m {
                let dj = if j < m / 2 { j } else { m - j };
                let key = (di.min(dj), di.max(dj));
                let v = *cache
                    .entry(key)
                    .or_insert_with(|| covariance(((di * di + dj * dj) as f64).sqrt() * dx, l0));
                t[i * m + j] = v;
            }
        }
        t
    };
    let mut planner = FftPlanner::<f64>::new();
    let fwd = planner.plan_fft_forward(m);
    let inv = planner.plan_fft_inverse(m);
    let fft2 = |buf: &mut [Complex<f64>], fft: &std::sync::Arc<dyn rustfft::Fft<f64>>| {
        super::fft::fft2(fft.as_ref(), buf, m, 0..m)
    };
    let mut kernel: Vec<Complex<f64>> = table.iter().map(|&v| Complex::new(v, 0.0)).collect();
    fft2(&mut kernel, &fwd);
    use rayon::prelude::*;
    let bf: Vec<Vec<f64>> = (0..na)
        .into_par_iter()
        .map(|a| {
            let mut buf = vec![Complex::new(0.0, 0.0); m * m];
            for (k, &p) in px.iter().enumerate() {
                buf[(p / res) * m + p % res] = Complex::new(f[k * na + a], 0.0);
            }
            fft2(&mut buf, &fwd);
            for (b, kv) in buf.iter_mut().zip(&kernel) {
                *b *= kv;
            }
            fft2(&mut buf, &inv);
            let s = 1.0 / (m * m) as f64;
            px.iter()
                .map(|&p| buf[(p / res) * m + p % res].re * s)
                .collect()
        })
        .collect();
    // M = Fᵀ (B F)
    // influence functions actuator-major, so the dot products below are contiguous
    let mut ft = vec![0.0; na * np];
    for (k, row) in f.chunks_exact(na).enumerate() {
        for (i, v) in row.iter().enumerate() {
            ft[i * np + k] = *v;
        }
    }
    let dot = |x: &[f64], y: &[f64]| -> f64 {
        let mut acc = [0.0f64; 8];
        for (a, b) in x.chunks_exact(8).zip(y.chunks_exact(8)) {
            for l in 0..8 {
                acc[l] += a[l] * b[l];
            }
        }
        let r = x.len() - x.len() % 8;
        acc.iter().sum::<f64>() + x[r..].iter().zip(&y[r..]).map(|(a, b)| a * b).sum::<f64>()
    };
    let mut cov = vec![0.0; na * na];
    for i in 0..na {
        for j in 0..=i {
            let s = dot(&ft[i * np..(i + 1) * np], &bf[j]);
            cov[i * na + j] = s;
            cov[j * na + i] = s;
        }
    }
    for i in 0..na {
        for j in 0..i {
            g[j * na + i] = g[i * na + j];
        }
    }
    // whitening W = U S^{-1/2}
    let (sg, ug) = symmetric_eigen(&g, na)?;
    if sg[0] <= 1e-12 * sg[na - 1] {
        return Err("influence functions are not independent over the pupil".into());
    }
    let mut w = vec![0.0; na * na];
    for i in 0..na {
        for j in 0..na {
            w[i * na + j] = ug[i * na + j] / sg[j].sqrt();
        }
    }
    // piston direction in whitened coordinates: a = Wᵀ Fᵀ 1, normalised
    let mut ft1 = vec![0.0; na];
    for row in f.chunks_exact(na) {
        for (o, v) in ft1.iter_mut().zip(row) {
            *o += v;
        }
    }
    let mut pa: Vec<f64> = (0..na)
        .map(|j| (0..na).map(|i| w[i * na + j] * ft1[i]).sum())
        .collect();
    let norm = pa.iter().map(|v| v * v).sum::<f64>().sqrt();
    for v in pa.iter_mut() {
        *v /= norm;
    }
    // K = P Wᵀ M W P with P = I − a aᵀ
    let mw: Vec<f64> = {
        let mut t = vec![0.0; na * na];
        for i in 0..na {
            for k in 0..na {
                let c = cov[i * na + k];
                for j in 0..na {
                    t[i * na + j] += c * w[k * na + j];
                }
            }
        }
        t
    };
    let mut k = vec![0.0; na * na];
    for i in 0..na {
        for l in 0..na {
            let c = w[l * na + i];
            for j in 0..na {
                k[i * na + j] += c * mw[l * na + j];
            }
        }
    }
    let project = |mat: &mut Vec<f64>| {
        // mat ← P mat P
        let ka: Vec<f64> = (0..na)
            .map(|i| (0..na).map(|j| mat[i * na + j] * pa[j]).sum())
            .collect();
        let aka: f64 = (0..na).map(|i| pa[i] * ka[i]).sum();
        for i in 0..na {
            for j in 0..na {
                mat[i * na + j] += -ka[i] * pa[j] - pa[i] * ka[j] + pa[i] * pa[j] * aka;
            }
        }
    };
    project(&mut k);
    for i in 0..na {
        for j in 0..i {
            let s = 0.5 * (k[i * na + j] + k[j * na + i]);
            k[i * na + j] = s;
            k[j * na + i] = s;
        }
    }
    let (_, v) = symmetric_eigen(&k, na)?;
    // modes by decreasing variance: the last eigenvectors first; the smallest (piston) dropped
    let nm = na - 1;
    let scale = (np as f64).sqrt(); // orthonormal over the pupil → 1 m RMS
    let mut m2c = vec![0.0; na * nm];
    for mode in 0..nm {
        let col = na - 1 - mode;
        for i in 0..na {
            let mut s = 0.0;
            for l in 0..na {
                s += w[i * na + l] * v[l * na + col];
            }
            m2c[i * nm + mode] = s * scale;
        }
    }
    Ok((m2c, nm))
}
