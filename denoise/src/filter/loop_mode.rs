//! The loop mode (issue 14, first part): the denoiser as a stateful loop component.
//!
//! In a closed loop the pupils do not move and the residual changes little from one frame to
//! the next, so the block matches and the noise level of a frame serve the next ones too.
//! A [`LoopDenoiser`] filters a time series of frames, in order, on the calling thread with warm
//! buffers, and **refreshes** the block matches of every translation and σ̂ every
//! [`LoopConfig::refresh`] frames (the first frame, and the first after a change of frame size
//! or a [`LoopDenoiser::reset`], always refresh). The frames in between reuse the matches and
//! σ̂ of the last refresh; everything else (assembly, transforms, threshold, aggregation, over
//! every translation) is done on each frame. With `refresh = 1` every frame is the per-frame
//! filter, bit for bit. A refreshed frame equals the per-frame filter's output on it.
//!
//! Scope: the configs of [`Denoiser::denoise_into`]'s reusable path (the `global` and `gat`
//! noise models, frame pupils, no bad-pixel map); others are an error at construction. The
//! loop mode runs on the calling thread, so its output does not depend on any thread pool.
//! Whether a refresh interval keeps the closed loop's Strehl ratio is for the loop to decide
//! (issue 14's experiment); it is not decided here.

use ndarray::{Array2, ArrayView2, ArrayViewMut2};

use super::{Denoised, Denoiser, MatchReuse, Workspace, check_frame};
use crate::DenoiseError;
use crate::config::{NoiseKind, PupilTransform};

/// Parameters of the loop mode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LoopConfig {
    /// Block matches and σ̂ are recomputed every `refresh` frames (≥ 1; 1 = every frame, the
    /// per-frame filter).
    pub refresh: usize,
}

impl Default for LoopConfig {
    /// `refresh = 1`: the per-frame filter (choose a larger interval in the loop).
    fn default() -> Self {
        LoopConfig { refresh: 1 }
    }
}

/// A [`Denoiser`] that filters a time series of frames, reusing block matches and σ̂ between
/// refreshes (see the module docs).
#[derive(Debug)]
pub struct LoopDenoiser {
    denoiser: Denoiser,
    config: LoopConfig,
    ws: Workspace,
    /// Frames filtered since construction or the last reset.
    count: u64,
    /// Frames filtered since the last refresh.
    since: u64,
    /// σ̂ and frame size of the last refresh, when its matches are kept.
    kept: Option<(f32, (usize, usize))>,
}

impl LoopDenoiser {
    /// A loop-mode denoiser; an error when `refresh` is 0 or the denoiser's config is outside
    /// the loop mode's scope (names the key).
    pub fn new(denoiser: Denoiser, config: LoopConfig) -> Result<Self, DenoiseError> {
        let bad = |key: &str, reason: &str| {
            Err(DenoiseError::Parameter {
                key: key.into(),
                reason: reason.into(),
            })
        };
        if config.refresh == 0 {
            return bad("loop.refresh", "must be ≥ 1 (1 = refresh every frame)");
        }
        let c = denoiser.config();
        if !matches!(c.noise, NoiseKind::Global | NoiseKind::Gat) {
            return bad(
                "noise",
                "the loop mode supports the global and gat noise models only",
            );
        }
        if c.pupils != PupilTransform::Frame {
            return bad("pupils", "the loop mode supports pupils = \"frame\" only");
        }
        if denoiser.bad_pixels().is_some() {
            return bad("bad_pixels", "the loop mode does not take a bad-pixel map");
        }
        Ok(LoopDenoiser {
            denoiser,
            config,
            ws: Workspace::default(),
            count: 0,
            since: 0,
            kept: None,
        })
    }

    /// The wrapped denoiser.
    pub fn denoiser(&self) -> &Denoiser {
        &self.denoiser
    }

    /// The loop-mode parameters.
    pub fn config(&self) -> LoopConfig {
        self.config
    }

    /// Frames filtered since construction or the last [`LoopDenoiser::reset`].
    pub fn frames(&self) -> u64 {
        self.count
    }

    /// Forget the kept matches and σ̂: the next frame refreshes (e.g. after a loop reset).
    pub fn reset(&mut self) {
        self.count = 0;
        self.since = 0;
        self.kept = None;
    }

    /// Denoise the next frame of the series into `out` (the frame's shape); returns the σ̂
    /// used (that of the last refresh). A frame rejected before filtering (non-finite pixel,
    /// too small, wrong output shape) leaves the series as it was.
    pub fn denoise_into(
        &mut self,
        frame: ArrayView2<'_, f32>,
        out: ArrayViewMut2<'_, f32>,
    ) -> Result<f32, DenoiseError> {
        let dims = check_frame(frame, self.denoiser.config.block)?;
        if out.dim() != dims {
            return Err(DenoiseError::OutputShape {
                out: out.dim(),
                frame: dims,
            });
        }
        let reuse = match self.kept {
            Some((_, d)) if d == dims => self.since < self.config.refresh as u64,
            _ => false,
        };
        let alpha = self.denoiser.frame_alpha(frame)?;
        let d = &self.denoiser;
        let result = if reuse {
            let sigma = self.kept.map(|k| k.0);
            self.ws.reuse = MatchReuse::Reuse;
            d.denoise_into_with(frame, alpha, sigma, &mut self.ws, out)
        } else {
            self.ws.reuse = MatchReuse::Refresh;
            self.ws.kept.clear();
            d.denoise_into_with(frame, alpha, None, &mut self.ws, out)
        };
        self.ws.reuse = MatchReuse::Off;
        match result {
            Ok(sigma) => {
                if !reuse {
                    // keep only matches of every translation (a general-path fallback keeps none)
                    let complete = self.ws.kept.len() == d.shifts.len()
                        && self.ws.kept.iter().all(|m| !m.positions.is_empty());
                    self.kept = complete.then_some((sigma, dims));
                    self.since = 0;
                }
                self.since += 1;
                self.count += 1;
                Ok(sigma)
            }
            Err(e) => {
                self.kept = None;
                Err(e)
            }
        }
    }

    /// Denoise the next frame of the series.
    pub fn denoise(&mut self, frame: ArrayView2<'_, f32>) -> Result<Denoised, DenoiseError> {
        let mut out = Array2::<f32>::zeros(frame.dim());
        let sigma = self.denoise_into(frame, out.view_mut())?;
        Ok(Denoised { frame: out, sigma })
    }
}
