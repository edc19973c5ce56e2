//! The public face of the collaborative filter of §2.1 (G-BM3D): [`Denoiser`] (build once, call
//! per frame: `denoise*`, `denoise_into*`, `match_blocks`), its results [`Denoised`] and
//! [`SchemeEstimates`], and the steps around the filter proper: frame validation, bad pixels,
//! noise estimation (global σ̂, per-pixel maps, GAT), the Hadamard channels and the α scheme.
//! Every entry point, the loop mode's included, is a thin wrapper over one filter path
//! (`translations`) that takes a request, a scratch and the parallelism.
//!
//! The filter lives in the submodules:
//!
//! - `plan`: what is decided once per padded frame size: the translations' transforms and the
//!   kernels of their volumes, the block matchers (with their path and CPU kernels);
//! - `request`: what one call asks for: α values, σ or a σ map, clip, which translations,
//!   where the block matches come from (fresh, keep, reuse), the temporal history, and whether
//!   it runs on the calling thread or the rayon pool;
//! - `scratch`: the buffers of one call (scratch only), sized for the request;
//! - `translations`: the one filter path: the translations 0, N/4, N/2 of the padded frame, each
//!   through block matching, assembly, transform, threshold, inverse and aggregation, and the
//!   sum of their numerator and weight images (stage 6);
//! - `assembly`: padding, translation (circular roll) and the frame-sized group volume of the
//!   matched blocks (stage 2, with the cycle-spin shift of stage 4);
//! - `shrinkage`: the filter side of the hard threshold and of cycle spinning (the threshold itself
//!   is `VolumeTransform::shrink` of `tetrad-bases`), the un-shifted average of the two spins
//!   (stages 3–4);
//! - `aggregation`: inverse-TV weighted aggregation of the filtered groups (stage 5);
//! - `loop_mode`: [`LoopDenoiser`], the filter over a time series, which owns the series
//!   state (kept matches and their age, the kept σ̂, the rotation, the history of frames).

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use ndarray::{Array2, ArrayView2, ArrayViewMut2};
use tetrad_bases::learned::FrameKl;
use tetrad_bases::{Basis, BasisKind, BasisSpec};
use tetrad_noise::{Gat, GatInverse, NoiseModel};

use crate::DenoiseError;
use crate::alpha::{AlphaScheme, FrameContext};
use crate::config::{DenoiseConfig, NoiseKind, PupilTransform};
use crate::matching::Matches;
use crate::noise::{FrameNoise, check_pilot, inpaint};
use crate::pupils;

mod aggregation;
mod assembly;
mod loop_mode;
mod plan;
mod request;
mod scratch;
mod shrinkage;
mod translations;

pub use loop_mode::{LoopConfig, LoopDenoiser};

use assembly::pad_reflect;
use plan::FramePlan;
use request::{
    FilterRequest, MatchSource, NoiseLevel, Parallelism, Temporal, Translations, check_levels,
};
use scratch::Scratch;

/// A denoised frame and the σ̂ it was filtered with.
#[derive(Clone, Debug, PartialEq)]
pub struct Denoised {
    /// The filtered frame, same shape as the input.
    pub frame: Array2<f32>,
    /// Noise σ̂ used (e-), before multiplication by α: the global σ̂, or for a per-pixel
    /// model the RMS σ̂ over the frame (√ of the mean variance); 1 for `gat` (stabilised).
    pub sigma: f32,
}

/// The paper's full-frame denoiser. Build once, call per frame; `&self` methods, safe to share
/// between threads. Translations run in parallel on the current rayon pool (except in
/// [`Denoiser::denoise_into`], which runs on the calling thread); results do not depend on the
/// number of threads.
#[derive(Debug)]
pub struct Denoiser {
    config: DenoiseConfig,
    basis: Arc<dyn Basis>,
    noise: Arc<dyn NoiseModel>,
    window: Vec<f32>,
    plans: Mutex<HashMap<(usize, usize), Arc<FramePlan>>>,
    /// Bad pixels (true = not trusted), checked against every frame's shape.
    bad_pixels: Option<Array2<bool>>,
    /// The planned GAT of the `gat` noise model.
    gat: Option<Gat>,
    /// The α scheme of the config.
    scheme: Box<dyn AlphaScheme>,
    /// The config's `translation_pixels` (computed once for [`Denoiser::denoise_into`]).
    shifts: Vec<usize>,
    /// The config's fixed `sigma` when the noise model is the [`tetrad_noise::FixedSigma`]
    /// that [`Denoiser::new`] builds for it (the σ̂ it would return, without its σ map).
    fixed_sigma: Option<f32>,
    /// The filter path's reused buffers, one set per concurrent caller.
    scratches: Mutex<Vec<Scratch>>,
    /// The whole-frame KL basis of a `kl:` basis, applied in place of the collaborative
    /// filter.
    frame_kl: Option<Arc<FrameKl>>,
}

/// The buffers of the filter on the calling thread, owned by the caller
/// ([`Denoiser::denoise_into_workspace`]), as faer's explicit scratch: every buffer one call
/// needs (the padded frame, block norms, matches, transform volumes, the aggregation's images)
/// and the σ̂ estimator's scratch. It serves any denoiser and any frame size: buffers grow on
/// the first frame of a size (what the call needs is planned from the frame and the request)
/// and are reused after; their contents are overwritten before use, so a workspace carries
/// nothing from one frame to the next and results never depend on which one a call gets.
#[derive(Debug, Default)]
pub struct Workspace {
    scratch: Scratch,
}

impl Workspace {
    /// An empty workspace (its buffers grow on the first call).
    pub fn new() -> Self {
        Workspace::default()
    }
}

/// What the loop mode asks of one frame beyond the per-frame filter (all translations, fresh
/// matches, spatial groups, σ̂ estimated: [`SeriesFrame::per_frame`]).
#[derive(Debug)]
struct SeriesFrame<'a> {
    translations: Translations,
    matches: MatchSource<'a>,
    temporal: Option<Temporal<'a>>,
    /// The kept σ̂ (None: estimated on this frame).
    sigma: Option<f32>,
}

impl SeriesFrame<'_> {
    fn per_frame() -> Self {
        SeriesFrame {
            translations: Translations::All,
            matches: MatchSource::Fresh,
            temporal: None,
            sigma: None,
        }
    }
}

/// Which path [`Denoiser::denoise_into_with`] took.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Ran {
    /// The request as asked, on the calling thread.
    AsAsked,
    /// The per-frame filter on the pool (a plugged-in per-pixel model): nothing of the series'
    /// request was used.
    PerFrame,
}

/// The estimates of one frame under the config's α scheme ([`Denoiser::denoise_scheme`]).
#[derive(Clone, Debug, PartialEq)]
pub struct SchemeEstimates {
    /// The distinct α values filtered at (> 0, ascending for a per-mode scheme).
    pub alphas: Vec<f64>,
    /// One denoised frame per α, in the order of `alphas`.
    pub frames: Vec<Array2<f32>>,
    /// σ̂ (as [`Denoised::sigma`]).
    pub sigma: f32,
    /// The frame context the scheme saw (measured flux, magnitude).
    pub context: FrameContext,
}

impl Denoiser {
    /// Build from a config: the basis and noise estimator named in it.
    pub fn new(config: DenoiseConfig) -> Result<Self, DenoiseError> {
        let frame_kl = match &config.basis {
            BasisSpec::Frame(p) => {
                config.validate()?;
                Some(Arc::new(FrameKl::load(p)?))
            }
            _ => None,
        };
        let basis = match frame_kl {
            // the tile plans are never made: a default basis fills the slot
            Some(_) => BasisKind::default().build(config.block, config.levels, config.depth_levels),
            None => config.basis.build_for(
                config.block,
                config.levels,
                config.depth_levels,
                Some(config.pupils.name()),
            )?,
        };
        let noise = FrameNoise::model_of(&config);
        let fixed_sigma = config.sigma.map(|s| s as f32);
        let mut d = Self::with_parts(config, basis, noise)?;
        d.fixed_sigma = fixed_sigma;
        d.frame_kl = frame_kl;
        Ok(d)
    }

    /// The whole-frame KL basis of a `kl:` config, if any.
    pub fn frame_kl(&self) -> Option<&FrameKl> {
        self.frame_kl.as_deref()
    }

    /// Build with any basis and noise model (the plug points).
    pub fn with_parts(
        config: DenoiseConfig,
        basis: Arc<dyn Basis>,
        noise: Arc<dyn NoiseModel>,
    ) -> Result<Self, DenoiseError> {
        config.validate()?;
        let n = config.block;
        let t: Vec<f64> = (0..n)
            .map(|i| {
                if n == 1 {
                    0.5
                } else {
                    0.1 + 0.8 * i as f64 / (n - 1) as f64
                }
            })
            .collect();
        let window = (0..n * n)
            .map(|i| {
                if config.sine_window {
                    ((std::f64::consts::PI * t[i / n]).sin()
                        * (std::f64::consts::PI * t[i % n]).sin()) as f32
                } else {
                    1.0
                }
            })
            .collect();
        let gat = match config.noise {
            NoiseKind::Gat => {
                let d = &config.detector;
                // x = g·F·Poisson + N(−g·F·(dark + background), RON² + Δ²/12): the subtracted
                // dark and background are Poisson counts too, hence the negative offset
                let floor = d.ron * d.ron + d.quantization_step * d.quantization_step / 12.0;
                Some(Gat::new(
                    d.signal_factor(),
                    floor.sqrt(),
                    -d.signal_factor() * (d.dark + d.background),
                )?)
            }
            _ => None,
        };
        let scheme = config.alpha_scheme.build(config.alpha);
        let shifts = config.translation_pixels();
        Ok(Denoiser {
            shifts,
            fixed_sigma: None,
            frame_kl: None,
            scratches: Mutex::new(Vec::new()),
            config,
            basis,
            noise,
            window,
            plans: Mutex::new(HashMap::new()),
            bad_pixels: None,
            gat,
            scheme,
        })
    }

    /// Mark bad (hot, dead) pixels: `true` = not trusted. Their values are replaced, before
    /// noise estimation, block matching and filtering, by the Gaussian-weighted mean of their
    /// good neighbours (σ = 1 px), and they are left out of the blind noise fit; the output
    /// at a bad pixel is the filter's estimate there. Every frame must have the map's shape.
    pub fn with_bad_pixels(mut self, bad: Array2<bool>) -> Self {
        self.bad_pixels = bad.iter().any(|&b| b).then_some(bad);
        self
    }

    /// The bad-pixel map, if any pixel is marked.
    pub fn bad_pixels(&self) -> Option<&Array2<bool>> {
        self.bad_pixels.as_ref()
    }

    /// Run `f` with a scratch from the pool (one per concurrent caller, kept warm).
    fn with_scratch<R>(&self, f: impl FnOnce(&mut Scratch) -> R) -> R {
        let mut scratch = self
            .scratches
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .pop()
            .unwrap_or_default();
        let r = f(&mut scratch);
        self.scratches
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(scratch);
        r
    }

    /// The configuration.
    pub fn config(&self) -> &DenoiseConfig {
        &self.config
    }

    /// Replace the α scheme built from the config's `alpha_scheme` by any other (the plug
    /// point): every path asks it — [`AlphaScheme::frame_alphas`] where the filter makes one
    /// estimate per α ([`Denoiser::denoise_scheme`]), [`AlphaScheme::single_alpha`] where it
    /// makes one ([`Denoiser::denoise`], the loop mode, [`Denoiser::denoise_into`]).
    pub fn with_alpha_scheme(mut self, scheme: Box<dyn AlphaScheme>) -> Self {
        self.scheme = scheme;
        self
    }

    /// The α scheme.
    pub fn alpha_scheme(&self) -> &dyn AlphaScheme {
        self.scheme.as_ref()
    }

    /// Denoise one frame at the α values of the config's α scheme ([`crate::alpha`]): one
    /// estimate for the `global` and `table` schemes, one per distinct non-zero α_k for
    /// `per_mode` (none when every α_k is 0), sharing the noise estimate, block matching and
    /// forward transforms. `magnitude` is needed by a table indexed by magnitude; the flux is
    /// the sum of the frame's pixels.
    pub fn denoise_scheme(
        &self,
        frame: ArrayView2<'_, f32>,
        pilot: Option<ArrayView2<'_, f32>>,
        magnitude: Option<f64>,
    ) -> Result<SchemeEstimates, DenoiseError> {
        check_frame(frame, self.config.block)?;
        if self.scheme.needs_magnitude() && !magnitude.is_some_and(f64::is_finite) {
            return Err(DenoiseError::Parameter {
                key: "alpha_scheme.by".into(),
                reason: "a table by magnitude needs the frame's magnitude (use by = \"flux\" \
                         when it is not known)"
                    .into(),
            });
        }
        let context = FrameContext {
            flux: frame.iter().map(|&v| f64::from(v)).sum(),
            magnitude,
        };
        let alphas = self.scheme.frame_alphas(&context);
        if alphas.is_empty() {
            let sigma = self.estimate_sigma(frame)?;
            return Ok(SchemeEstimates {
                alphas,
                frames: Vec::new(),
                sigma,
                context,
            });
        }
        let (frames, sigma) = self.denoise_at_alphas(frame, pilot, &alphas)?;
        Ok(SchemeEstimates {
            alphas,
            frames,
            sigma,
            context,
        })
    }

    /// The noise model.
    pub fn noise_model(&self) -> &dyn NoiseModel {
        self.noise.as_ref()
    }

    /// Estimate σ̂ of a frame with the configured noise model: the global σ̂, or for a
    /// per-pixel model the RMS σ̂ (√ of the mean variance over the frame); 1 for `gat`.
    pub fn estimate_sigma(&self, frame: ArrayView2<'_, f32>) -> Result<f32, DenoiseError> {
        check_frame(frame, self.config.block)?;
        let work = self.trusted(frame)?;
        let frame: ArrayView2<'_, f32> = match &work {
            Some(w) => w.view(),
            None => frame.reborrow(),
        };
        Ok(self.frame_noise(frame, None)?.sigma())
    }

    /// The frame with bad pixels replaced (None when there are none).
    fn trusted(&self, frame: ArrayView2<'_, f32>) -> Result<Option<Array2<f32>>, DenoiseError> {
        match &self.bad_pixels {
            None => Ok(None),
            Some(bad) => {
                if bad.dim() != frame.dim() {
                    return Err(DenoiseError::BadPixelShape {
                        map: bad.dim(),
                        frame: frame.dim(),
                    });
                }
                Ok(Some(inpaint(frame, bad.view())))
            }
        }
    }

    /// The noise of a (checked, bad pixels replaced) frame under the configured model.
    fn frame_noise(
        &self,
        frame: ArrayView2<'_, f32>,
        pilot: Option<ArrayView2<'_, f32>>,
    ) -> Result<FrameNoise, DenoiseError> {
        let good = self.bad_pixels.as_ref().map(|b| b.mapv(|x| !x));
        FrameNoise::estimate(
            self.noise.as_ref(),
            frame,
            pilot,
            good.as_ref().map(|g| g.view()),
        )
    }

    /// Denoise one frame with σ̂ from the noise model and the configured α.
    pub fn denoise(&self, frame: ArrayView2<'_, f32>) -> Result<Denoised, DenoiseError> {
        self.denoise_with_pilot(frame, None)
    }

    /// Denoise one frame; `pilot` is the signal estimate ŝ of the `map` and `fit` models (e.g.
    /// the previous denoised frame or the running mean frame of a loop, same shape as the
    /// frame); None (or another noise model) uses the configured default (the smoothed frame).
    pub fn denoise_with_pilot(
        &self,
        frame: ArrayView2<'_, f32>,
        pilot: Option<ArrayView2<'_, f32>>,
    ) -> Result<Denoised, DenoiseError> {
        let alpha = self.frame_alpha(frame)?;
        let (mut out, sigma) = self.denoise_at_alphas(frame, pilot, &[alpha])?;
        Ok(Denoised {
            frame: out.pop().unwrap_or_default(),
            sigma,
        })
    }

    /// The α of a single-estimate path ([`Denoiser::denoise_with_pilot`], the loop mode, the
    /// C handle): the α scheme's own [`AlphaScheme::single_alpha`] for this frame (no magnitude
    /// here), or the `alpha` key where the scheme has none (per-mode; a magnitude table).
    fn frame_alpha(&self, frame: ArrayView2<'_, f32>) -> Result<f64, DenoiseError> {
        let flux = if self.scheme.needs_flux() {
            check_frame(frame, self.config.block)?;
            frame.iter().map(|&v| f64::from(v)).sum()
        } else {
            0.0
        };
        let ctx = FrameContext {
            flux,
            magnitude: None,
        };
        Ok(self.scheme.single_alpha(&ctx).unwrap_or(self.config.alpha))
    }

    /// [`Denoiser::denoise`] into a caller's buffer, reusing the denoiser's own buffers:
    /// writes the filtered frame into `out` (the frame's shape; any layout) and returns σ̂
    /// (as [`Denoised::sigma`]). The output bits are those of [`Denoiser::denoise`].
    ///
    /// Everything runs on the calling thread (no rayon: translations, cycle spins and the tile
    /// rows of block matching in order). Each concurrent caller takes its own set of buffers
    /// from the denoiser (one per thread after the first call of each), sized on the first
    /// frame of a size.
    ///
    /// **Allocations.** After a first call on a frame size, later calls on frames of that size
    /// allocate nothing on the heap when: no bad-pixel map is set, `pupils = "frame"`, the noise
    /// model is `global` with a fixed `sigma` or a built-in σ̂ estimator (`paper`, the default,
    /// `chen`, `mad`, and any model whose [`NoiseModel::global_sigma_with`] allocates nothing:
    /// its [`tetrad_noise::NoiseScratch`] is kept with the buffers) or `gat`, the α scheme is
    /// not a table by flux, and the basis is a built-in one (`bior1.5`, `bior4.4`, `haar`,
    /// `dct`; learned bases are not covered). Otherwise the result is the same but some steps
    /// allocate per frame: a plugged-in model without [`NoiseModel::global_sigma_with`] (its
    /// [`NoiseModel::estimate`] map), the flux table's α list, and for the `map` and `fit`
    /// models, bad pixels and the Hadamard channels the whole call goes through
    /// [`Denoiser::denoise`] and is copied into `out`.
    pub fn denoise_into(
        &self,
        frame: ArrayView2<'_, f32>,
        out: ArrayViewMut2<'_, f32>,
    ) -> Result<f32, DenoiseError> {
        self.with_scratch(|scratch| self.denoise_into_scratch(frame, scratch, out))
    }

    /// [`Denoiser::denoise_into`] with the caller's buffers: the explicit form, of which
    /// `denoise_into` is the thin wrapper that takes a [`Workspace`] from the denoiser's own
    /// pool. Same bits, same allocation behaviour; the workspace stays with the caller (one per
    /// thread), so a real-time loop can own, pin and pre-warm it.
    pub fn denoise_into_workspace(
        &self,
        frame: ArrayView2<'_, f32>,
        workspace: &mut Workspace,
        out: ArrayViewMut2<'_, f32>,
    ) -> Result<f32, DenoiseError> {
        self.denoise_into_scratch(frame, &mut workspace.scratch, out)
    }

    /// The body of [`Denoiser::denoise_into`] on the buffers of `scratch`.
    fn denoise_into_scratch(
        &self,
        frame: ArrayView2<'_, f32>,
        scratch: &mut Scratch,
        mut out: ArrayViewMut2<'_, f32>,
    ) -> Result<f32, DenoiseError> {
        let (h0, w0) = check_frame(frame, self.config.block)?;
        if out.dim() != (h0, w0) {
            return Err(DenoiseError::OutputShape {
                out: out.dim(),
                frame: (h0, w0),
            });
        }
        let reusable = self.bad_pixels.is_none()
            && self.config.pupils == PupilTransform::Frame
            && matches!(self.config.noise, NoiseKind::Global | NoiseKind::Gat);
        if !reusable {
            let d = self.denoise(frame)?;
            out.assign(&d.frame);
            return Ok(d.sigma);
        }
        let alpha = self.frame_alpha(frame)?;
        let series = SeriesFrame::per_frame();
        let (sigma, _) =
            self.denoise_into_with(frame, alpha, series, Parallelism::Calling, scratch, out)?;
        Ok(sigma)
    }

    /// [`Denoiser::denoise_into`] for the `global` and `gat` models, no bad pixels, the frame
    /// pupils (checked by the caller), as `series` asks, on the calling thread or the current
    /// rayon pool (`parallelism`, the same bits) with the buffers of `scratch`. Returns σ̂ and
    /// the path taken.
    fn denoise_into_with(
        &self,
        frame: ArrayView2<'_, f32>,
        alpha: f64,
        series: SeriesFrame<'_>,
        parallelism: Parallelism,
        scratch: &mut Scratch,
        mut out: ArrayViewMut2<'_, f32>,
    ) -> Result<(f32, Ran), DenoiseError> {
        let (h0, w0) = frame.dim();
        let SeriesFrame {
            translations,
            matches,
            temporal,
            sigma: given_sigma,
        } = series;
        let alphas = [alpha];
        let request = |noise| FilterRequest {
            alphas: &alphas,
            noise,
            clip: self.config.clip_negative,
            translations,
            matches,
            temporal,
            parallelism,
        };
        if let Some(gat) = &self.gat {
            // as `denoise_at_alphas`: the stabilised frame at σ = 1, then the exact inverse
            let mut z = std::mem::take(&mut scratch.stabilised);
            z.clear();
            z.extend(frame.iter().map(|&x| gat.forward(f64::from(x)) as f32));
            let zv = ArrayView2::from_shape((h0, w0), &z[..]).expect("frame-sized buffer");
            let r = self.filter(
                zv,
                request(NoiseLevel::Uniform(1.0)),
                scratch,
                &mut [out.view_mut()],
            );
            scratch.stabilised = z;
            r?;
            out.mapv_inplace(|v| gat.inverse(f64::from(v), GatInverse::Exact) as f32);
            return Ok((1.0, Ran::AsAsked));
        }
        let sigma = match given_sigma.or(self.fixed_sigma) {
            Some(s) => s,
            None => match self.noise.global_sigma_with(frame, &mut scratch.noise) {
                // the σ̂ of `frame_noise` (the constant of the model's σ map), with reused
                // buffers; a NaN σ̂ takes the general path as `FrameNoise::estimate` would
                Some(Ok(s)) if !(s as f32).is_nan() => s as f32,
                Some(Err(e)) => return Err(e.into()),
                _ => match self.frame_noise(frame, None)? {
                    FrameNoise::Uniform(s) => s,
                    // a plugged-in per-pixel model: the general path
                    noise @ FrameNoise::Map { .. } => {
                        let outs = self.filter_frames(frame, &noise, &alphas)?;
                        out.assign(&outs[0]);
                        return Ok((noise.sigma(), Ran::PerFrame));
                    }
                },
            },
        };
        self.filter(
            frame,
            request(NoiseLevel::Uniform(sigma)),
            scratch,
            &mut [out],
        )?;
        Ok((sigma, Ran::AsAsked))
    }

    /// The per-frame filter of a frame validated by [`check_frame`] (bad pixels replaced) on
    /// the rayon pool, at each of `alphas`, with the pupils' channels of the config: the
    /// entry of [`Denoiser::denoise_alphas`] and [`Denoiser::denoise_at_alphas`].
    fn filter_frames(
        &self,
        frame: ArrayView2<'_, f32>,
        noise: &FrameNoise,
        alphas: &[f64],
    ) -> Result<Vec<Array2<f32>>, DenoiseError> {
        let (h0, w0) = frame.dim();
        check_levels(noise.sigma(), alphas)?;
        let hadamard = self.config.pupils == PupilTransform::Hadamard;
        let channels = if hadamard {
            pupils::check_even((h0, w0))?;
            Some(pupils::forward(frame))
        } else {
            None
        };
        let frame = match &channels {
            Some(c) => c.view(),
            None => frame.reborrow(),
        };
        // the variance of the Hadamard channels (a map of the frame's shape; another shape is
        // the filter's error)
        let channel_variance = match noise {
            FrameNoise::Map { variance, .. } if hadamard && variance.dim() == (h0, w0) => {
                Some(pupils::variance(variance.view()))
            }
            _ => None,
        };
        let level = match noise {
            FrameNoise::Uniform(s) => NoiseLevel::Uniform(*s),
            FrameNoise::Map { variance, sigma } => NoiseLevel::Map {
                variance: channel_variance.as_ref().unwrap_or(variance).view(),
                sigma: *sigma,
            },
        };
        // inside the aggregation the clip applies to the filtered image: off for the signed
        // Hadamard channels, whose pixel frame is clipped after the inverse below
        let clip = self.config.clip_negative && !hadamard;
        let request = FilterRequest::per_frame(alphas, level, clip, Parallelism::Pool);
        let mut outs: Vec<Array2<f32>> = alphas.iter().map(|_| Array2::zeros((h0, w0))).collect();
        let mut views: Vec<ArrayViewMut2<'_, f32>> =
            outs.iter_mut().map(|o| o.view_mut()).collect();
        self.with_scratch(|scratch| self.filter(frame, request, scratch, &mut views))?;
        if hadamard {
            for out in &mut outs {
                let mut pixels = pupils::inverse(out.view());
                if self.config.clip_negative {
                    pixels.mapv_inplace(|v| v.max(0.0));
                }
                *out = pixels;
            }
        }
        Ok(outs)
    }

    /// Denoise one frame at several α values with the configured noise model (global σ̂, map,
    /// fit or GAT, with the bad-pixel map), as [`Denoiser::denoise_with_pilot`] does for the
    /// configured α: the noise is estimated once and block matching and the forward transforms
    /// are shared. Returns one frame per α, in order, and the σ̂ (the RMS σ̂ of a per-pixel
    /// model, 1 for `gat`).
    pub fn denoise_at_alphas(
        &self,
        frame: ArrayView2<'_, f32>,
        pilot: Option<ArrayView2<'_, f32>>,
        alphas: &[f64],
    ) -> Result<(Vec<Array2<f32>>, f32), DenoiseError> {
        let (h0, w0) = check_frame(frame, self.config.block)?;
        if let Some(p) = pilot {
            check_pilot(p, (h0, w0))?;
        }
        let work = self.trusted(frame)?;
        let frame: ArrayView2<'_, f32> = match &work {
            Some(w) => w.view(),
            None => frame.reborrow(),
        };
        if let Some(gat) = &self.gat {
            let z = frame.mapv(|x| gat.forward(f64::from(x)) as f32);
            let noise = FrameNoise::Uniform(1.0);
            let out = self.filter_frames(z.view(), &noise, alphas)?;
            let back = out
                .into_iter()
                .map(|d| d.mapv(|v| gat.inverse(f64::from(v), GatInverse::Exact) as f32))
                .collect();
            return Ok((back, 1.0));
        }
        let noise = self.frame_noise(frame, pilot)?;
        let out = self.filter_frames(frame, &noise, alphas)?;
        Ok((out, noise.sigma()))
    }

    /// Denoise one frame with a given σ̂ and the configured α.
    pub fn denoise_with_sigma(
        &self,
        frame: ArrayView2<'_, f32>,
        sigma: f32,
    ) -> Result<Array2<f32>, DenoiseError> {
        let mut out = self.denoise_alphas(frame, sigma, &[self.config.alpha])?;
        Ok(out.pop().unwrap_or_default())
    }

    /// Denoise one frame at several α values at once. Block matching and the forward transforms
    /// are shared (they do not depend on α), so each extra α costs one threshold, one inverse
    /// transform and one aggregation. Returns one frame per α, in order.
    pub fn denoise_alphas(
        &self,
        frame: ArrayView2<'_, f32>,
        sigma: f32,
        alphas: &[f64],
    ) -> Result<Vec<Array2<f32>>, DenoiseError> {
        check_frame(frame, self.config.block)?;
        self.filter_frames(frame, &FrameNoise::Uniform(sigma), alphas)
    }

    /// Block matching of a frame as the filter does it (padded, no translation).
    pub fn match_blocks(&self, frame: ArrayView2<'_, f32>) -> Result<Matches, DenoiseError> {
        let (h0, w0) = check_frame(frame, self.config.block)?;
        let plan = self.plan_for(h0, w0)?;
        let padded = pad_reflect(frame, plan.grid.h, plan.grid.w);
        Ok(plan.matcher.match_frame(&padded))
    }

    fn plan_for(&self, h0: usize, w0: usize) -> Result<Arc<FramePlan>, DenoiseError> {
        let m = lcm(self.config.block, self.basis.spatial_multiple().max(1));
        let (h, w) = (h0.div_ceil(m) * m, w0.div_ceil(m) * m);
        let mut plans = self.plans.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(p) = plans.get(&(h, w)) {
            return Ok(p.clone());
        }
        let p = Arc::new(FramePlan::new(&self.config, self.basis.as_ref(), (h, w))?);
        plans.insert((h, w), p.clone());
        Ok(p)
    }
}

/// Validate a frame: at least one block, all pixels finite. Returns (rows, cols).
pub(crate) fn check_frame(
    frame: ArrayView2<'_, f32>,
    block: usize,
) -> Result<(usize, usize), DenoiseError> {
    let (h, w) = frame.dim();
    if h < block || w < block {
        return Err(DenoiseError::FrameTooSmall {
            rows: h,
            cols: w,
            block,
        });
    }
    for ((row, col), &value) in frame.indexed_iter() {
        if !value.is_finite() {
            return Err(DenoiseError::NonFinite { row, col, value });
        }
    }
    Ok((h, w))
}

fn gcd(a: usize, b: usize) -> usize {
    if b == 0 { a } else { gcd(b, a % b) }
}

fn lcm(a: usize, b: usize) -> usize {
    a / gcd(a, b) * b
}
