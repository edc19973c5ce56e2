//! The FFT path of block matching: one 2D cross-correlation (f64) of each reference block with
//! its search window, whose approximate distances only shortlist the candidates; the matcher
//! then recomputes theirs with the direct path's arithmetic (`Matcher::match_row`), so both
//! paths give the same matches.

use std::sync::Arc;

use rustfft::num_complex::Complex;
use rustfft::{Fft, FftPlanner};

use super::direct::Window;

/// The FFTs of one matcher: rows and cols of the (M + N − 1)² padded window.
#[derive(Clone)]
pub(super) struct FftPlan {
    py: usize,
    px: usize,
    fwd_r: Arc<dyn Fft<f64>>,
    inv_r: Arc<dyn Fft<f64>>,
    fwd_c: Arc<dyn Fft<f64>>,
    inv_c: Arc<dyn Fft<f64>>,
}

impl FftPlan {
    /// The plan for `block`×`block` blocks and a `win` (rows, cols) search window.
    pub(super) fn new(block: usize, win: (usize, usize)) -> Self {
        let py = win.0 + block - 1;
        let px = win.1 + block - 1;
        let mut p = FftPlanner::<f64>::new();
        FftPlan {
            py,
            px,
            fwd_r: p.plan_fft_forward(px),
            inv_r: p.plan_fft_inverse(px),
            fwd_c: p.plan_fft_forward(py),
            inv_c: p.plan_fft_inverse(py),
        }
    }
}

/// The buffers of one tile row's cross-correlations.
#[derive(Default)]
pub(super) struct FftBuffers {
    win: Vec<Complex<f64>>,
    refb: Vec<Complex<f64>>,
    col: Vec<Complex<f64>>,
    out: Vec<f64>,
    /// Scratch of the FFTs (`process_with_scratch`: what `process` allocates per call).
    scratch: Vec<Complex<f64>>,
}

impl FftBuffers {
    /// Cross-correlation of the `n × n` reference `r` with its window `win` by 2D FFTs (f64):
    /// the approximate inner products, window row-major.
    pub(super) fn correlate(
        &mut self,
        plan: &FftPlan,
        r: &[f32],
        n: usize,
        win: Window<'_>,
    ) -> &[f64] {
        let Window {
            ext,
            ew,
            py,
            px,
            my,
            mx,
        } = win;
        let (ph, pw) = (plan.py, plan.px);
        self.win.clear();
        self.win.resize(ph * pw, Complex::new(0.0, 0.0));
        self.refb.clear();
        self.refb.resize(ph * pw, Complex::new(0.0, 0.0));
        for u in 0..ph {
            for v in 0..pw {
                self.win[u * pw + v].re = ext[(py + u) * ew + px + v] as f64;
            }
        }
        for a in 0..n {
            for b in 0..n {
                self.refb[a * pw + b].re = r[a * n + b] as f64;
            }
        }
        self.fft2(plan, true, true);
        self.fft2(plan, false, true);
        for (wv, rv) in self.win.iter_mut().zip(&self.refb) {
            *wv *= rv.conj();
        }
        self.fft2(plan, true, false);
        let scale = 1.0 / (ph * pw) as f64;
        self.out.clear();
        self.out.resize(my * mx, 0.0);
        for i in 0..my {
            for j in 0..mx {
                self.out[i * mx + j] = self.win[i * pw + j].re * scale;
            }
        }
        &self.out
    }

    fn fft2(&mut self, plan: &FftPlan, window: bool, forward: bool) {
        let (ph, pw) = (plan.py, plan.px);
        let buf = if window {
            &mut self.win
        } else {
            &mut self.refb
        };
        let (row_fft, col_fft) = if forward {
            (&plan.fwd_r, &plan.fwd_c)
        } else {
            (&plan.inv_r, &plan.inv_c)
        };
        let need = row_fft
            .get_inplace_scratch_len()
            .max(col_fft.get_inplace_scratch_len());
        if self.scratch.len() < need {
            self.scratch.resize(need, Complex::new(0.0, 0.0));
        }
        row_fft.process_with_scratch(buf, &mut self.scratch);
        self.col.resize(ph, Complex::new(0.0, 0.0));
        for v in 0..pw {
            for u in 0..ph {
                self.col[u] = buf[u * pw + v];
            }
            col_fft.process_with_scratch(&mut self.col, &mut self.scratch);
            for u in 0..ph {
                buf[u * pw + v] = self.col[u];
            }
        }
    }
}
