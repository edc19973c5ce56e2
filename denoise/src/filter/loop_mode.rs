//! The loop mode: the denoiser as a stateful loop component.
//!
//! In a closed loop the pupils do not move and the residual changes little from one frame to
//! the next, so the block matches and the noise level of a frame serve the next ones too. A
//! [`LoopDenoiser`] filters a time series of frames, in order, on the calling thread with warm
//! buffers ([`LoopConfig`], from the filter config's loop keys):
//!
//! - **Reuse.** A translation's block matches are kept and reused while they are younger than
//!   [`LoopConfig::refresh`] frames; σ̂ is re-estimated every [`LoopConfig::sigma_refresh`]
//!   frames. The first frame, and the first after a change of frame size or a
//!   [`LoopDenoiser::reset`], refresh everything. With both intervals 1 every frame is the
//!   per-frame filter, bit for bit, and a frame that refreshes everything equals it.
//! - **Rotation** ([`LoopConfig::rotate`]): one translation per frame, the config's translations
//!   in turn (frame n filters translation n mod T); with fresh matches and σ̂ that frame is the
//!   per-frame filter with that one translation, bit for bit.
//! - **Spatio-temporal groups** ([`LoopConfig::temporal`] = L, [`LoopConfig::temporal_positions`]
//!   = P): the padded frames of the last L frames are kept; block matching finds `K − P·L`
//!   spatial matches of the current frame (the reference first), and each group is the first P
//!   of them with their blocks in the current and the L earlier frames (position-major), then
//!   the remaining spatial matches: K blocks, so the group volume, its transform and the
//!   threshold are the spatial ones. Blocks of earlier frames are read from the stack of
//!   extended frames (`extend_stack_for_blocks`) and never aggregated: only the current frame's
//!   blocks are written back. Causal: the frames before the current one, as they came (noisy).
//!   The first L frames of a series have no full history and are the spatial filter.
//!
//! Scope: the configs of [`Denoiser::denoise_into`]'s reusable path (the `global` and `gat`
//! noise models, frame pupils, no bad-pixel map); others are an error at construction. The
//! loop mode runs on the calling thread (running the two cycle spins on two threads was
//! measured slower), so its output does not depend on any thread pool. Whether a variant keeps
//! the closed loop's Strehl ratio is for the loop to decide (`tetrad experiment loop-mode`).
//!
//! The series state (the kept matches and their age, the kept σ̂, the frame count that sets
//! the rotation, the history of frames) is the loop denoiser's own ([`Series`]); each frame
//! turns it into a request of the one filter path (which translation, matches fresh and kept
//! or reused, the history), whose scratch holds only scratch.

use std::collections::VecDeque;

use ndarray::{Array2, ArrayView2, ArrayViewMut2};

use super::request::{MatchSource, Parallelism, Temporal, Translations};
use super::scratch::Scratch;
use super::{Denoised, Denoiser, Ran, SeriesFrame, check_frame};
use crate::DenoiseError;
use crate::config::{NoiseKind, PupilTransform};
use crate::matching::Matches;

/// Parameters of the loop mode (the filter config's `loop_*` and `temporal*` keys, see
/// [`crate::DenoiseConfig::loop_config`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LoopConfig {
    /// A translation's block matches are reused while they are younger than `refresh` frames
    /// (≥ 1; 1 = match on every frame). Without rotation: matched every `refresh` frames.
    pub refresh: usize,
    /// σ̂ is re-estimated every `sigma_refresh` frames (≥ 1).
    pub sigma_refresh: usize,
    /// One translation per frame, in turn (frame n filters translation n mod T).
    pub rotate: bool,
    /// Spatio-temporal groups: frames of history L (0 = spatial groups, the paper).
    pub temporal: usize,
    /// Spatio-temporal groups: the matched positions P that take their earlier blocks too.
    pub temporal_positions: usize,
}

impl LoopConfig {
    /// Matches and σ̂ refreshed every `refresh` frames, all translations, spatial groups.
    pub fn with_refresh(refresh: usize) -> Self {
        LoopConfig {
            refresh,
            sigma_refresh: refresh,
            ..LoopConfig::default()
        }
    }

    /// The spatial matches per group on the current frame: `group_size − P·L`.
    pub fn spatial_matches(&self, group_size: usize) -> usize {
        group_size.saturating_sub(self.temporal_positions * self.temporal)
    }
}

impl std::fmt::Display for LoopConfig {
    /// E.g. `refresh 6, sigma every 20, rotate, temporal 3 x 4`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "refresh {}", self.refresh)?;
        if self.sigma_refresh != self.refresh {
            write!(f, ", sigma every {}", self.sigma_refresh)?;
        }
        if self.rotate {
            write!(f, ", rotate")?;
        }
        if self.temporal > 0 {
            write!(
                f,
                ", temporal {} x {}",
                self.temporal, self.temporal_positions
            )?;
        }
        Ok(())
    }
}

impl Default for LoopConfig {
    /// `refresh = 1`, all translations, spatial groups: the per-frame filter.
    fn default() -> Self {
        LoopConfig {
            refresh: 1,
            sigma_refresh: 1,
            rotate: false,
            temporal: 0,
            temporal_positions: 0,
        }
    }
}

/// A [`Denoiser`] that filters a time series of frames, reusing block matches and σ̂ between
/// refreshes, and optionally one translation per frame and spatio-temporal groups (see the
/// module docs).
#[derive(Debug)]
pub struct LoopDenoiser {
    denoiser: Denoiser,
    config: LoopConfig,
    /// The filter path's buffers (nothing in them carries over from one frame to the next).
    scratch: Scratch,
    series: Series,
    /// Run each frame on the current rayon pool ([`LoopDenoiser::set_parallel`]).
    parallel: bool,
}

/// The state of a series of frames.
#[derive(Debug, Default)]
struct Series {
    /// Frames filtered since construction or the last reset (frame n filters translation
    /// n mod T with rotation).
    count: u64,
    /// Frame size of the series (the kept state belongs to it).
    dims: Option<(usize, usize)>,
    /// Per translation: the frame at which its kept matches were found (None: none kept).
    matched_at: Vec<Option<u64>>,
    /// Per translation: the matches found at that frame.
    kept: Vec<Matches>,
    /// The kept σ̂ and the frame it was estimated on.
    sigma_at: Option<(u64, f32)>,
    /// The padded earlier frames of the series, most recent first (spatio-temporal groups).
    history: VecDeque<Vec<f32>>,
    /// Whether the last frame had spatio-temporal groups (a change refreshes the matches).
    temporal: bool,
}

impl Series {
    /// Forget the kept matches, σ̂ and the history (not the count).
    fn forget(&mut self) {
        self.dims = None;
        self.matched_at.iter_mut().for_each(|m| *m = None);
        self.sigma_at = None;
        self.history.clear();
    }
}

impl LoopDenoiser {
    /// The frame size (pixels) from which running each frame on the pool
    /// ([`LoopDenoiser::set_parallel`]) is faster on two cores (96², where aggregation runs in
    /// bands of rows; at the VLT's 48² the pool's hand-offs cost more than they save). `tetrad
    /// denoise` uses it to choose.
    pub const PARALLEL_PIXELS: usize = 96 * 96;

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
            return bad("loop_refresh", "must be ≥ 1 (1 = refresh every frame)");
        }
        if config.sigma_refresh == 0 {
            return bad("loop_sigma_refresh", "must be ≥ 1 (1 = every frame)");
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
        // the plans' matcher finds `group_size − P·L` matches from the denoiser's config, which
        // `Denoiser::new` has validated (block 8, group size 16, P·(L + 1) ≤ 16): the loop
        // config must say the same
        if config.temporal > 0
            && c.loop_config()
                .map(|lc| (lc.temporal, lc.temporal_positions))
                != Some((config.temporal, config.temporal_positions))
        {
            return bad(
                "temporal",
                "the LoopConfig's temporal and temporal_positions must be the denoiser \
                 config's (set them in the DenoiseConfig)",
            );
        }
        let n = denoiser.shifts.len();
        Ok(LoopDenoiser {
            denoiser,
            config,
            scratch: Scratch::default(),
            series: Series {
                matched_at: vec![None; n],
                ..Series::default()
            },
            parallel: false,
        })
    }

    /// The loop mode of the denoiser's own config ([`crate::DenoiseConfig::loop_config`]; the
    /// per-frame filter's `LoopConfig::default()` when it sets no loop key).
    pub fn from_denoiser(denoiser: Denoiser) -> Result<Self, DenoiseError> {
        let config = denoiser.config().loop_config().unwrap_or_default();
        LoopDenoiser::new(denoiser, config)
    }

    /// Whether each frame is filtered on the current rayon pool (`true`: its translations, the
    /// two cycle spins of each and the rows of block matching and of aggregation in parallel,
    /// for frames of 96² pixels or more) or on the calling thread (`false`, the default: at the
    /// VLT's 48² a pool's hand-offs cost more than they save). The same bits either way, at
    /// any thread count.
    pub fn set_parallel(&mut self, parallel: bool) {
        self.parallel = parallel;
    }

    /// Whether frames run on the rayon pool ([`LoopDenoiser::set_parallel`]).
    pub fn parallel(&self) -> bool {
        self.parallel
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
        self.series.count
    }

    /// Forget the kept matches, σ̂ and the history: the next frame starts a new series (e.g.
    /// after a loop reset).
    pub fn reset(&mut self) {
        self.series.count = 0;
        self.series.forget();
    }

    /// Denoise the next frame of the series into `out` (the frame's shape); returns the σ̂
    /// used (that of the last σ̂ refresh). A frame rejected before filtering (non-finite pixel,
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
        let alpha = self.denoiser.frame_alpha(frame)?;
        let series = &mut self.series;
        if series.dims != Some(dims) {
            series.forget();
        }
        let c = self.config;
        let n = series.count;
        let nt = self.denoiser.shifts.len();
        let tis = if c.rotate {
            (n % nt as u64) as usize..(n % nt as u64) as usize + 1
        } else {
            0..nt
        };
        // spatio-temporal groups once L earlier frames are there; the first such frame matches
        let temporal = c.temporal > 0 && series.history.len() == c.temporal;
        if temporal != series.temporal {
            series.matched_at.iter_mut().for_each(|m| *m = None);
        }
        series.temporal = temporal;
        let fresh = |at: Option<u64>, every: usize| at.is_some_and(|a| n - a < every as u64);
        let reuse = tis
            .clone()
            .all(|ti| fresh(series.matched_at[ti], c.refresh));
        let sigma = series
            .sigma_at
            .filter(|&(a, _)| fresh(Some(a), c.sigma_refresh))
            .map(|(_, s)| s);
        let request = SeriesFrame {
            translations: if c.rotate {
                Translations::Only(tis.start)
            } else {
                Translations::All
            },
            matches: if reuse {
                MatchSource::Reuse(&series.kept)
            } else {
                MatchSource::Keep(&mut series.kept)
            },
            temporal: temporal.then_some(Temporal {
                history: &series.history,
                positions: c.temporal_positions,
            }),
            sigma,
        };
        let scratch = &mut self.scratch;
        let parallelism = if self.parallel {
            Parallelism::Pool
        } else {
            Parallelism::Calling
        };
        let result =
            self.denoiser
                .denoise_into_with(frame, alpha, request, parallelism, scratch, out);
        match result {
            Ok((s, Ran::AsAsked)) => {
                if !reuse {
                    for ti in tis {
                        series.matched_at[ti] = Some(n);
                    }
                }
                if sigma.is_none() {
                    series.sigma_at = Some((n, s));
                }
                series.dims = Some(dims);
                if c.temporal > 0 {
                    // this frame (padded) becomes the most recent one of the history
                    let mut buf = if series.history.len() == c.temporal {
                        series.history.pop_back().unwrap_or_default()
                    } else {
                        Vec::new()
                    };
                    buf.clear();
                    buf.extend_from_slice(scratch.padded());
                    series.history.push_front(buf);
                }
                series.count += 1;
                Ok(s)
            }
            Ok((s, Ran::PerFrame)) => {
                // the per-frame filter ran (nothing kept): the next frame starts afresh
                series.forget();
                series.count += 1;
                Ok(s)
            }
            Err(e) => {
                series.forget();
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
