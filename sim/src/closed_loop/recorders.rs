//! The built-in observers: the science metrics every run keeps, and the recordings a caller asks
//! for ([`crate::RunOptions`]): long-exposure PSF, residual modal coefficients, modal telemetry
//! and detector frames.

use super::observer::{Needs, Observer, RunContext, StepView};
use super::project;
use crate::control::ModalTelemetry;
use crate::error::SimError;

/// The science metrics of [`crate::RunResult`]: the residual RMS of every step and the
/// long-exposure on-axis Strehl ratio summed over the recorded steps.
#[derive(Clone, Debug, Default)]
pub struct Science {
    k: f64,
    /// Residual RMS of every observed step (nm).
    pub rms_steps: Vec<f64>,
    /// Σ over the recorded steps of |⟨exp(iφ)⟩|² over the pupil.
    pub long_exposure_sum: f64,
    pupil_px: Vec<usize>,
}

impl Observer for Science {
    fn begin(&mut self, run: &RunContext<'_>) -> Result<(), SimError> {
        let cfg = &run.system.config;
        self.k = 2.0 * std::f64::consts::PI / cfg.science.wavelength;
        self.rms_steps = Vec::with_capacity(cfg.run.iterations);
        self.long_exposure_sum = 0.0;
        self.pupil_px = run.pupil_pixels.to_vec();
        Ok(())
    }

    fn observe(&mut self, s: &StepView<'_>) {
        self.rms_steps.push(s.residual_rms_nm);
        if s.recorded {
            let (mut re, mut im) = (0.0, 0.0);
            for &p in &self.pupil_px {
                let ph = self.k * (s.residual[p] - s.piston);
                re += ph.cos();
                im += ph.sin();
            }
            let n = self.pupil_px.len() as f64;
            self.long_exposure_sum += (re * re + im * im) / (n * n);
        }
    }
}

/// The long-exposure science PSF: |FFT(pupil · exp(iφ))|² summed over the recorded steps on a
/// grid zero-padded by `padding`.
pub struct PsfRecorder {
    padding: usize,
    acc: Option<PsfAccumulator>,
    k: f64,
}

impl PsfRecorder {
    /// A recorder with zero padding factor `padding` (4: λ/(4D) pixels).
    pub fn new(padding: usize) -> Self {
        PsfRecorder {
            padding: padding.max(1),
            acc: None,
            k: 0.0,
        }
    }

    /// The centred PSF, `(side, side² values)`, in units of the diffraction-limited peak (its
    /// maximum is the long-exposure peak Strehl ratio); `None` before a run.
    pub fn finish(self) -> Option<(usize, Vec<f64>)> {
        self.acc.map(PsfAccumulator::finish)
    }
}

impl Observer for PsfRecorder {
    fn begin(&mut self, run: &RunContext<'_>) -> Result<(), SimError> {
        let cfg = &run.system.config;
        let pupil = cfg.telescope.pupil();
        self.acc = Some(PsfAccumulator::new(
            cfg.telescope.resolution,
            self.padding,
            &pupil,
        ));
        self.k = 2.0 * std::f64::consts::PI / cfg.science.wavelength;
        Ok(())
    }

    fn observe(&mut self, s: &StepView<'_>) {
        if let (true, Some(acc)) = (s.recorded, self.acc.as_mut()) {
            acc.add(s.residual, s.piston, self.k);
        }
    }
}

/// The residual's coefficients on the first `n` modes of the basis at every step (m RMS,
/// `[steps][modes]`).
pub struct KlRecorder {
    n: usize,
    modes: Vec<Vec<f64>>,
    pupil_px: Vec<usize>,
    /// The coefficients, `[steps][n_modes()]` row-major.
    pub coefficients: Vec<f32>,
}

impl KlRecorder {
    /// Record the first `n` modes (at most the basis's).
    pub fn new(n: usize) -> Self {
        KlRecorder {
            n,
            modes: Vec::new(),
            pupil_px: Vec::new(),
            coefficients: Vec::new(),
        }
    }

    /// Modes recorded per step.
    pub fn n_modes(&self) -> usize {
        self.n
    }
}

impl Observer for KlRecorder {
    fn begin(&mut self, run: &RunContext<'_>) -> Result<(), SimError> {
        self.n = self.n.min(run.system.n_modes_available);
        self.modes = run.system.mode_opds(self.n);
        self.pupil_px = run.pupil_pixels.to_vec();
        self.coefficients.clear();
        Ok(())
    }

    fn observe(&mut self, s: &StepView<'_>) {
        for m in &self.modes {
            self.coefficients
                .push(project(s.residual, m, &self.pupil_px) as f32);
        }
    }
}

/// Modal telemetry of the controlled modes at every step: the atmosphere's (the true
/// pseudo-open-loop disturbance) and the residual's coefficients (m RMS) and the measurement —
/// what OMGI is trained on.
#[derive(Default)]
pub struct TelemetryRecorder {
    modes: Vec<Vec<f64>>,
    pupil_px: Vec<usize>,
    /// The telemetry.
    pub telemetry: ModalTelemetry,
}

impl Observer for TelemetryRecorder {
    fn begin(&mut self, run: &RunContext<'_>) -> Result<(), SimError> {
        self.modes = run.system.mode_opds(run.n_modes);
        self.pupil_px = run.pupil_pixels.to_vec();
        self.telemetry = ModalTelemetry {
            n_modes: run.n_modes,
            ..Default::default()
        };
        Ok(())
    }

    fn observe(&mut self, s: &StepView<'_>) {
        let tm = &mut self.telemetry;
        for m in &self.modes {
            tm.pol.push(project(s.atmosphere, m, &self.pupil_px));
            tm.residual.push(project(s.residual, m, &self.pupil_px));
        }
        tm.measurement.extend_from_slice(s.measurement);
    }
}

/// Detector frames recorded during a run ([`crate::RunOptions::frame_stride`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RecordedFrames {
    /// Frame side (pixels); frames are `side × side`, row-major.
    pub side: usize,
    /// Loop step of each recorded frame.
    pub steps: Vec<usize>,
    /// Noise-free expected frames (e-), `[frames][side²]` concatenated.
    pub noiseless: Vec<f32>,
    /// The noisy frames as read (e-), same layout.
    pub noisy: Vec<f32>,
}

/// The noiseless and the noisy detector frame (before the frame processor) every `stride`
/// recorded steps.
pub struct FrameRecorder {
    stride: usize,
    discard: usize,
    /// The frames.
    pub frames: RecordedFrames,
}

impl FrameRecorder {
    /// Record every `stride`-th step after the discarded ones.
    pub fn new(stride: usize) -> Self {
        FrameRecorder {
            stride: stride.max(1),
            discard: 0,
            frames: RecordedFrames::default(),
        }
    }
}

impl Observer for FrameRecorder {
    fn needs(&self) -> Needs {
        Needs { raw_frame: true }
    }

    fn begin(&mut self, run: &RunContext<'_>) -> Result<(), SimError> {
        self.discard = run.system.config.run.discard;
        self.frames = RecordedFrames {
            side: run.system.pyramid.detector_size(),
            ..Default::default()
        };
        Ok(())
    }

    fn observe(&mut self, s: &StepView<'_>) {
        if s.recorded
            && (s.step - self.discard).is_multiple_of(self.stride)
            && let Some(raw) = s.raw_frame
        {
            let rec = &mut self.frames;
            rec.steps.push(s.step);
            rec.noiseless
                .extend(s.expected_frame.iter().map(|&e| e as f32));
            rec.noisy.extend(raw.iter().copied());
        }
    }
}

/// Long-exposure PSF: |FFT(pupil · exp(iφ))|² summed over steps on a zero-padded grid.
struct PsfAccumulator {
    res: usize,
    side: usize,
    pupil: Vec<f64>,
    sum: Vec<f64>,
    steps: usize,
    fft: std::sync::Arc<dyn rustfft::Fft<f64>>,
}

impl PsfAccumulator {
    fn new(res: usize, pad: usize, pupil: &[f64]) -> Self {
        let side = res * pad;
        let mut planner = rustfft::FftPlanner::<f64>::new();
        PsfAccumulator {
            res,
            side,
            pupil: pupil.to_vec(),
            sum: vec![0.0; side * side],
            steps: 0,
            fft: planner.plan_fft_forward(side),
        }
    }

    fn add(&mut self, residual: &[f64], mean: f64, k: f64) {
        use rustfft::num_complex::Complex;
        let (n, res) = (self.side, self.res);
        let mut buf = vec![Complex::new(0.0, 0.0); n * n];
        for i in 0..res {
            for j in 0..res {
                let a = self.pupil[i * res + j];
                if a > 0.0 {
                    buf[i * n + j] = Complex::from_polar(a, k * (residual[i * res + j] - mean));
                }
            }
        }
        crate::optics::fft::fft2(self.fft.as_ref(), &mut buf, n, 0..res);
        for (s, c) in self.sum.iter_mut().zip(&buf) {
            *s += c.norm_sqr();
        }
        self.steps += 1;
    }

    /// Centred PSF normalised by the diffraction-limited peak (Σ pupil)² per step.
    fn finish(self) -> (usize, Vec<f64>) {
        let n = self.side;
        let a: f64 = self.pupil.iter().sum();
        let norm = 1.0 / (a * a * self.steps.max(1) as f64);
        let mut out = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                out[((i + n / 2) % n) * n + (j + n / 2) % n] = self.sum[i * n + j] * norm;
            }
        }
        (n, out)
    }
}

#[cfg(test)]
mod tests {
    use super::PsfAccumulator;

    fn disc(res: usize) -> Vec<f64> {
        let c = (res as f64 - 1.0) / 2.0;
        (0..res * res)
            .map(|p| {
                let (i, j) = ((p / res) as f64 - c, (p % res) as f64 - c);
                if (i * i + j * j).sqrt() <= res as f64 / 2.0 {
                    1.0
                } else {
                    0.0
                }
            })
            .collect()
    }

    /// Zero residual: the PSF peaks at the centre at exactly the diffraction limit (1); a pure
    /// tilt of s λ/(pad·D) over the pupil moves the whole PSF by s pixels along the tilt and keeps
    /// its peak at 1 (a tilt is a shift of the far field); a piston changes nothing.
    #[test]
    fn a_pure_tilt_shifts_the_psf_and_keeps_its_peak() {
        let (res, pad, lambda) = (32usize, 4usize, 2.2e-6);
        let k = 2.0 * std::f64::consts::PI / lambda;
        let pupil = disc(res);
        let run = |opd: &[f64], mean: f64| {
            let mut acc = PsfAccumulator::new(res, pad, &pupil);
            acc.add(opd, mean, k);
            acc.add(opd, mean, k);
            acc.finish()
        };
        let (n, flat) = run(&vec![0.0; res * res], 0.0);
        assert_eq!(n, res * pad);
        let centre = flat[(n / 2) * n + n / 2];
        assert!((centre - 1.0).abs() < 1e-12, "{centre}");
        assert!(flat.iter().all(|&v| v <= 1.0 + 1e-12));
        for (shift_x, shift_y) in [(3i64, 0i64), (0, -5), (2, 7)] {
            // OPD = λ·(sx·j + sy·i)/(pad·res) + a piston of 1 µm removed as the mean
            let opd: Vec<f64> = (0..res * res)
                .map(|p| {
                    let (i, j) = ((p / res) as f64, (p % res) as f64);
                    lambda * (shift_x as f64 * j + shift_y as f64 * i) / n as f64 + 1e-6
                })
                .collect();
            let (_, tilted) = run(&opd, 1e-6);
            let mut worst = 0.0f64;
            for i in 0..n {
                for j in 0..n {
                    let (ti, tj) = (
                        (i as i64 + shift_y).rem_euclid(n as i64) as usize,
                        (j as i64 + shift_x).rem_euclid(n as i64) as usize,
                    );
                    worst = worst.max((tilted[ti * n + tj] - flat[i * n + j]).abs());
                }
            }
            assert!(worst < 1e-9, "shift ({shift_x}, {shift_y}): {worst}");
            let peak =
                tilted[((n as i64 / 2 + shift_y) as usize) * n + (n as i64 / 2 + shift_x) as usize];
            assert!((peak - 1.0).abs() < 1e-9, "{peak}");
        }
    }
}
