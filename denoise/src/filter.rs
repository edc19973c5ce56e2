//! The collaborative filter: block matching → frame-sized group volume → one 3D transform →
//! hard threshold → inverse (with cycle spinning) → inverse-TV weighted aggregation, repeated
//! over frame translations.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use ndarray::{Array2, ArrayView2, ArrayViewMut2};
use tetrad_bases::{Basis, CoefficientNoise, VolumeShape, VolumeTransform};
use tetrad_noise::{Gat, GatInverse, NoiseModel, NoiseScratch};

use crate::DenoiseError;
use crate::alpha::{AlphaScheme, AlphaSchemeConfig, FrameContext, TableAxis};
use crate::config::{DenoiseConfig, NoiseKind, PupilTransform};
use crate::matching::{MatchScratch, Matcher, Matches};
use crate::noise::{FrameNoise, check_pilot, inpaint};
use crate::pupils;

/// A denoised frame and the σ̂ it was filtered with.
#[derive(Clone, Debug, PartialEq)]
pub struct Denoised {
    /// The filtered frame, same shape as the input.
    pub frame: Array2<f32>,
    /// Noise σ̂ used (e-), before multiplication by α: the global σ̂, or for a per-pixel
    /// model the RMS σ̂ over the frame (√ of the mean variance); 1 for `gat` (stabilised).
    pub sigma: f32,
}

/// Numerator and weight images of one translation, for one α.
type NumWeight = (Vec<f32>, Vec<f32>);

/// Everything that depends only on the (padded) frame size.
#[derive(Debug)]
struct FramePlan {
    rows: usize,
    cols: usize,
    /// One transform per translation (in the order of `translation_pixels`), planned with the
    /// frame position of the translated tile grid.
    transforms: Vec<(usize, Arc<dyn VolumeTransform>)>,
    matcher: Matcher,
}

impl FramePlan {
    fn transform(&self, t: usize) -> &Arc<dyn VolumeTransform> {
        let i = self
            .transforms
            .iter()
            .position(|(s, _)| *s == t)
            .unwrap_or(0);
        &self.transforms[i].1
    }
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
    /// Reused volume-sized buffers (their contents are always overwritten before use).
    buffers: Mutex<Vec<Vec<f32>>>,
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
    /// Reused buffers of [`Denoiser::denoise_into`], one set per concurrent caller.
    workspaces: Mutex<Vec<Workspace>>,
}

/// Every buffer of one [`Denoiser::denoise_into`] call, kept between calls (they grow on the
/// first frame of a size, then are reused: contents are always overwritten or zeroed first).
#[derive(Debug, Default)]
struct Workspace {
    /// The GAT-stabilised frame (`gat` model), frame shape.
    stabilised: Vec<f32>,
    /// The σ̂ estimator's buffers ([`NoiseModel::global_sigma_with`]).
    noise: NoiseScratch,
    /// The padded frame and its block norms.
    padded: Vec<f32>,
    norms: Vec<f32>,
    /// The translated frame and norms of one translation.
    g: Vec<f32>,
    g_norms: Vec<f32>,
    matches: Matches,
    match_scratch: MatchScratch,
    /// Block pixel indices (used only by geometries other than 8×8 blocks with K = 16).
    index: BlockIndex,
    assemble_index: (Vec<usize>, Vec<usize>),
    ext: Vec<f32>,
    /// The volume of each cycle spin, and the transforms' scratch.
    volumes: [Vec<f32>; 2],
    scratch: Vec<f32>,
    agg: AggBuffers,
    /// One translation's numerator or weight image rolled back to padded coordinates.
    rolled: Vec<f32>,
    /// Numerator and weight summed over translations.
    num: Vec<f32>,
    wgt: Vec<f32>,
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
        let basis = config.basis.build_for(
            config.block,
            config.levels,
            config.depth_levels,
            Some(config.pupils.name()),
        )?;
        let noise: Arc<dyn NoiseModel> = match config.sigma {
            Some(s) => Arc::new(tetrad_noise::FixedSigma { sigma: s as f32 }),
            None => Arc::from(config.estimator.build()),
        };
        let fixed_sigma = config.sigma.map(|s| s as f32);
        let mut d = Self::with_parts(config, basis, noise)?;
        d.fixed_sigma = fixed_sigma;
        Ok(d)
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
            workspaces: Mutex::new(Vec::new()),
            config,
            basis,
            noise,
            window,
            plans: Mutex::new(HashMap::new()),
            buffers: Mutex::new(Vec::new()),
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

    /// A buffer of `len` values with arbitrary contents, from the pool.
    fn take(&self, len: usize) -> Vec<f32> {
        let mut pool = self.buffers.lock().unwrap_or_else(|e| e.into_inner());
        // the most recently returned buffer of exactly this length (the same sizes recur every
        // frame: nothing to fill), else one large enough (no reallocation), else any
        let pick = pool
            .iter()
            .rposition(|b| b.len() == len)
            .or_else(|| pool.iter().rposition(|b| b.capacity() >= len));
        let mut b = match pick {
            Some(i) => pool.swap_remove(i),
            None => pool.pop().unwrap_or_default(),
        };
        drop(pool);
        b.resize(len, 0.0);
        b
    }

    /// Return a buffer to the pool.
    fn give(&self, b: Vec<f32>) {
        if b.capacity() == 0 {
            // (a buffer moved out with `mem::take`): nothing to keep, and it must not crowd
            // the real buffers out of the pool
            return;
        }
        let mut pool = self.buffers.lock().unwrap_or_else(|e| e.into_inner());
        if pool.len() < 64 {
            pool.push(b);
        }
    }

    /// The configuration.
    pub fn config(&self) -> &DenoiseConfig {
        &self.config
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
            &self.config,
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

    /// The α of [`Denoiser::denoise_with_pilot`]: a flux table gives this frame's α; the global
    /// scheme, a magnitude table (no magnitude here) and a per-mode scheme use the `alpha` key.
    fn frame_alpha(&self, frame: ArrayView2<'_, f32>) -> Result<f64, DenoiseError> {
        Ok(match &self.config.alpha_scheme {
            AlphaSchemeConfig::Table {
                by: TableAxis::Flux,
                ..
            } => {
                check_frame(frame, self.config.block)?;
                let flux = frame.iter().map(|&v| f64::from(v)).sum();
                self.scheme
                    .frame_alphas(&FrameContext {
                        flux,
                        magnitude: None,
                    })
                    .first()
                    .copied()
                    .unwrap_or(self.config.alpha)
            }
            _ => self.config.alpha,
        })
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
        let mut ws = self
            .workspaces
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .pop()
            .unwrap_or_default();
        let result = self.denoise_into_with(frame, alpha, &mut ws, out);
        self.workspaces
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(ws);
        result
    }

    /// [`Denoiser::denoise_into`] for the `global` and `gat` models, no bad pixels, the frame
    /// pupils (checked by the caller), with the buffers of `ws`.
    fn denoise_into_with(
        &self,
        frame: ArrayView2<'_, f32>,
        alpha: f64,
        ws: &mut Workspace,
        mut out: ArrayViewMut2<'_, f32>,
    ) -> Result<f32, DenoiseError> {
        let (h0, w0) = frame.dim();
        let clip = self.config.clip_negative;
        if let Some(gat) = &self.gat {
            // as `denoise_at_alphas`: the stabilised frame at σ = 1, then the exact inverse
            let mut z = std::mem::take(&mut ws.stabilised);
            z.clear();
            z.extend(frame.iter().map(|&x| gat.forward(f64::from(x)) as f32));
            let zv = ArrayView2::from_shape((h0, w0), &z[..]).expect("frame-sized buffer");
            let r = self.filter_into(zv, 1.0, alpha, clip, ws, out.view_mut());
            ws.stabilised = z;
            r?;
            out.mapv_inplace(|v| gat.inverse(f64::from(v), GatInverse::Exact) as f32);
            return Ok(1.0);
        }
        let sigma = match self.fixed_sigma {
            Some(s) => s,
            None => match self.noise.global_sigma_with(frame, &mut ws.noise) {
                // the σ̂ of `frame_noise` (the constant of the model's σ map), with reused
                // buffers; a NaN σ̂ takes the general path as `FrameNoise::estimate` would
                Some(Ok(s)) if !(s as f32).is_nan() => s as f32,
                Some(Err(e)) => return Err(e.into()),
                _ => match self.frame_noise(frame, None)? {
                    FrameNoise::Uniform(s) => s,
                    // a plugged-in per-pixel model: the general path
                    noise @ FrameNoise::Map { .. } => {
                        let outs = self.filter_checked(frame, (h0, w0), &noise, &[alpha])?;
                        out.assign(&outs[0]);
                        return Ok(noise.sigma());
                    }
                },
            },
        };
        self.filter_into(frame, sigma, alpha, clip, ws, out)?;
        Ok(sigma)
    }

    /// [`Denoiser::filter_checked`] for one α, white noise of σ `sigma` and the frame pupils,
    /// on the calling thread with the buffers of `ws`, into `out`: the same arithmetic in the
    /// same order (translations summed in order).
    fn filter_into(
        &self,
        frame: ArrayView2<'_, f32>,
        sigma: f32,
        alpha: f64,
        clip: bool,
        ws: &mut Workspace,
        mut out: ArrayViewMut2<'_, f32>,
    ) -> Result<(), DenoiseError> {
        if !sigma.is_finite() || sigma < 0.0 {
            return Err(DenoiseError::Parameter {
                key: "sigma".into(),
                reason: format!("must be finite and ≥ 0, got {sigma}"),
            });
        }
        if !alpha.is_finite() || alpha < 0.0 {
            return Err(DenoiseError::Parameter {
                key: "alpha".into(),
                reason: format!("must be finite and ≥ 0, got {alpha}"),
            });
        }
        let (h0, w0) = frame.dim();
        let plan = self.plan_for(h0, w0)?;
        let (h, w) = (plan.rows, plan.cols);
        pad_reflect_into(frame, h, w, &mut ws.padded);
        plan.matcher
            .norm_map_into(&ws.padded, &mut ws.match_scratch, &mut ws.norms);
        for acc in [&mut ws.num, &mut ws.wgt] {
            acc.clear();
            acc.resize(h * w, 0.0);
        }
        for &t in &self.shifts {
            self.one_translation_into(&plan, t, sigma, clip, alpha, ws)?;
            // back to padded coordinates, added in translation order as `filter_checked` does
            let AggBuffers { tiles, .. } = &ws.agg;
            for (img, acc) in [(&tiles.num, &mut ws.num), (&tiles.wgt, &mut ws.wgt)] {
                roll2_into(img, h, w, h - t % h, w - t % w, &mut ws.rolled);
                for (a, v) in acc.iter_mut().zip(&ws.rolled) {
                    *a += v;
                }
            }
        }
        for ((y, x), o) in out.indexed_iter_mut() {
            *o = ws.num[y * w + x] / ws.wgt[y * w + x];
        }
        Ok(())
    }

    /// [`Denoiser::one_translation`] for one α and white noise, on the calling thread with the
    /// buffers of `ws`: the numerator and weight images (translated coordinates) are left in
    /// `ws.agg.tiles`.
    fn one_translation_into(
        &self,
        plan: &FramePlan,
        t: usize,
        sigma: f32,
        clip: bool,
        alpha: f64,
        ws: &mut Workspace,
    ) -> Result<(), DenoiseError> {
        let (h, w) = (plan.rows, plan.cols);
        let n = self.config.block;
        let k = self.config.group_size;
        roll2_into(&ws.padded, h, w, t, t, &mut ws.g);
        roll2_into(&ws.norms, h, w, t, t, &mut ws.g_norms);
        plan.matcher
            .match_frame_into(&ws.g, &ws.g_norms, &mut ws.match_scratch, &mut ws.matches);
        let fixed = n == 8 && k == 16 && h >= n && w >= n;
        if !fixed {
            ws.index.fill(&ws.matches, n, h, w);
        }
        let transform = plan.transform(t);
        let len = transform.shape().len();
        let pre_haar = transform.leading_depth_haar() && fixed;
        let spins = if self.config.cycle_spin { 2 } else { 1 };
        for spin in 0..spins {
            let v = &mut ws.volumes[spin];
            v.resize(len, 0.0);
            if pre_haar {
                assemble_8x16_haar_in(&ws.g, h, w, &ws.matches, v, spin, &mut ws.ext);
            } else if fixed {
                assemble_fixed::<8, 16>(&ws.g, h, w, &ws.matches, v, spin, &mut ws.ext);
            } else {
                let (g, m, bi) = (&ws.g, &ws.matches, &ws.index);
                assemble_impl_in(g, h, w, n, k, m, bi, v, spin, &mut ws.assemble_index);
            }
            // the scratch's length as `one_translation` takes it (contents never read)
            ws.scratch.resize(transform.scratch_len(), 0.0);
            if pre_haar {
                transform.forward_after_depth_haar_unchecked(v, &mut ws.scratch);
            } else {
                transform.forward_unchecked(v, &mut ws.scratch);
            }
            transform.shrink(v, CoefficientNoise::Uniform(sigma), alpha as f32);
            if pre_haar {
                transform.inverse_before_depth_haar_unchecked(v, &mut ws.scratch);
            } else {
                transform.inverse_unchecked(v, &mut ws.scratch);
            }
        }
        let eps = (self.config.tv_epsilon as f32 * sigma).max(1e-6);
        let [est, spun] = &ws.volumes;
        let spun = self.config.cycle_spin.then_some(&spun[..]);
        let m = &ws.matches;
        if pre_haar {
            let tiles = &mut ws.agg.tiles;
            aggregate_8x16_haar_in(est, spun, clip, h, w, m, &self.window, eps, tiles);
        } else if fixed {
            aggregate_fixed_in::<8, 16>(est, spun, clip, h, w, m, &self.window, eps, &mut ws.agg);
        } else {
            let (bi, win) = (&ws.index, &self.window);
            aggregate_impl_in(est, spun, clip, h, w, n, k, m, bi, win, eps, &mut ws.agg);
        }
        Ok(())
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
            let out = self.filter_checked(z.view(), (h0, w0), &noise, alphas)?;
            let back = out
                .into_iter()
                .map(|d| d.mapv(|v| gat.inverse(f64::from(v), GatInverse::Exact) as f32))
                .collect();
            return Ok((back, 1.0));
        }
        let noise = self.frame_noise(frame, pilot)?;
        let out = self.filter_checked(frame, (h0, w0), &noise, alphas)?;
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
        let dims = check_frame(frame, self.config.block)?;
        self.filter_checked(frame, dims, &FrameNoise::Uniform(sigma), alphas)
    }

    /// [`Denoiser::denoise_alphas`] on a frame already validated by [`check_frame`].
    fn filter_checked(
        &self,
        frame: ArrayView2<'_, f32>,
        (h0, w0): (usize, usize),
        noise: &FrameNoise,
        alphas: &[f64],
    ) -> Result<Vec<Array2<f32>>, DenoiseError> {
        let sigma = noise.sigma();
        if !sigma.is_finite() || sigma < 0.0 {
            return Err(DenoiseError::Parameter {
                key: "sigma".into(),
                reason: format!("must be finite and ≥ 0, got {sigma}"),
            });
        }
        if let Some(a) = alphas.iter().find(|a| !a.is_finite() || **a < 0.0) {
            return Err(DenoiseError::Parameter {
                key: "alpha".into(),
                reason: format!("must be finite and ≥ 0, got {a}"),
            });
        }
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
        // inside the aggregation the clip applies to the filtered image: off for the signed
        // Hadamard channels, whose pixel frame is clipped after the inverse below
        let clip = self.config.clip_negative && !hadamard;
        let plan = self.plan_for(h0, w0)?;
        let (h, w) = (plan.rows, plan.cols);
        let padded = pad_reflect(frame, h, w);
        let shifts = self.config.translation_pixels();
        // per-pixel variance, padded like the frame
        let variance = match noise {
            FrameNoise::Uniform(_) => None,
            FrameNoise::Map { variance, .. } => {
                if variance.dim() != (h0, w0) {
                    return Err(DenoiseError::Parameter {
                        key: "noise".into(),
                        reason: format!(
                            "variance map is {:?} for a {h0}x{w0} frame",
                            variance.dim()
                        ),
                    });
                }
                if hadamard {
                    Some(pad_reflect(pupils::variance(variance.view()).view(), h, w))
                } else {
                    Some(pad_reflect(variance.view(), h, w))
                }
            }
        };

        // the block norms of the padded frame, shared by the translations (rolled with it)
        let norms = plan.matcher.norm_map(&padded);
        let per_shift: Vec<Vec<(Vec<f32>, Vec<f32>)>> = {
            use rayon::prelude::*;
            shifts
                .par_iter()
                .map(|&t| {
                    let v = variance.as_deref();
                    self.one_translation(&plan, &padded, &norms, v, t, (sigma, clip), alphas)
                })
                .collect::<Result<_, _>>()?
        };

        let mut outs = Vec::with_capacity(alphas.len());
        for ai in 0..alphas.len() {
            let mut num = vec![0f32; h * w];
            let mut wgt = vec![0f32; h * w];
            for res in &per_shift {
                let (n, g) = &res[ai];
                for i in 0..h * w {
                    num[i] += n[i];
                    wgt[i] += g[i];
                }
            }
            let out = Array2::from_shape_fn((h0, w0), |(y, x)| num[y * w + x] / wgt[y * w + x]);
            if hadamard {
                let mut pixels = pupils::inverse(out.view());
                if self.config.clip_negative {
                    pixels.mapv_inplace(|v| v.max(0.0));
                }
                outs.push(pixels);
            } else {
                outs.push(out);
            }
        }
        Ok(outs)
    }

    /// Block matching of a frame as the filter does it (padded, no translation).
    pub fn match_blocks(&self, frame: ArrayView2<'_, f32>) -> Result<Matches, DenoiseError> {
        let (h0, w0) = check_frame(frame, self.config.block)?;
        let plan = self.plan_for(h0, w0)?;
        let padded = pad_reflect(frame, plan.rows, plan.cols);
        Ok(plan.matcher.match_frame(&padded))
    }

    fn plan_for(&self, h0: usize, w0: usize) -> Result<Arc<FramePlan>, DenoiseError> {
        let m = lcm(self.config.block, self.basis.spatial_multiple().max(1));
        let (h, w) = (h0.div_ceil(m) * m, w0.div_ceil(m) * m);
        let mut plans = self.plans.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(p) = plans.get(&(h, w)) {
            return Ok(p.clone());
        }
        let shape = VolumeShape {
            depth: self.config.group_size,
            rows: h,
            cols: w,
        };
        let transforms = self
            .config
            .translation_pixels()
            .into_iter()
            .map(|t| Ok((t, self.basis.plan_at(shape, (t % h, t % w))?)))
            .collect::<Result<Vec<_>, DenoiseError>>()?;
        let matcher = Matcher::new(
            h,
            w,
            self.config.block,
            self.config.group_size,
            self.config.search_window,
            self.config.matching,
        );
        let p = Arc::new(FramePlan {
            rows: h,
            cols: w,
            transforms,
            matcher,
        });
        plans.insert((h, w), p.clone());
        Ok(p)
    }

    /// One translation: returns (numerator, weight) images in padded-frame coordinates, per α.
    /// With a per-pixel `variance` (padded frame), each coefficient is thresholded at α times
    /// its own σ (the variance volume assembled like the data, propagated exactly); `sigma`
    /// (then the RMS σ̂) only sets the aggregation ε.
    #[allow(clippy::too_many_arguments)]
    fn one_translation(
        &self,
        plan: &FramePlan,
        padded: &[f32],
        norms: &[f32],
        variance: Option<&[f32]>,
        t: usize,
        (sigma, clip): (f32, bool),
        alphas: &[f64],
    ) -> Result<Vec<NumWeight>, DenoiseError> {
        let (h, w) = (plan.rows, plan.cols);
        let n = self.config.block;
        let k = self.config.group_size;
        // g[y][x] = padded[(y + t) mod h][(x + t) mod w]
        let g = roll2(padded, h, w, t, t);
        let gv = variance.map(|v| roll2(v, h, w, t, t));
        let matches = plan
            .matcher
            .match_frame_with_norms(&g, &roll2(norms, h, w, t, t));
        let bi = LazyIndex::new(&matches, n, h, w);
        let transform = plan.transform(t);
        let shape = transform.shape();
        let len = shape.len();
        // cycle spinning: the second volume is the first circularly shifted by (1, 1, 1)
        let spins: &[usize] = if self.config.cycle_spin {
            &[0, 1]
        } else {
            &[0]
        };
        // the default geometry with a transform that starts by a Haar step along depth: that
        // step is done while assembling, and its inverse while aggregating
        let pre_haar = transform.leading_depth_haar() && n == 8 && k == 16 && h >= n && w >= n;
        let mut filtered: Vec<Vec<Vec<f32>>> = {
            use rayon::prelude::*;
            spins
                .par_iter()
                .map(|&spin| -> Result<Vec<Vec<f32>>, DenoiseError> {
                    let mut v = self.take(len);
                    if pre_haar {
                        assemble_8x16_haar(&g, h, w, &matches, &mut v, spin);
                    } else {
                        assemble(&g, h, w, n, &matches, &bi, &mut v, spin);
                    }
                    // per-coefficient σ: the variance volume with the same matches and shift
                    let sd = match &gv {
                        None => None,
                        Some(gv) => {
                            let mut vv = self.take(len);
                            assemble(gv, h, w, n, &matches, &bi, &mut vv, spin);
                            let mut cv = self.take(len);
                            transform.coefficient_variance(&vv, &mut cv)?;
                            self.give(vv);
                            for c in cv.iter_mut() {
                                *c = c.max(0.0).sqrt();
                            }
                            Some(cv)
                        }
                    };
                    // a scratch of the transform's own length: no re-zeroing per call
                    let mut scratch = self.take(transform.scratch_len());
                    if pre_haar {
                        transform.forward_after_depth_haar_unchecked(&mut v, &mut scratch);
                    } else {
                        transform.forward_unchecked(&mut v, &mut scratch);
                    }
                    let mut out = Vec::with_capacity(alphas.len());
                    for (ai, &a) in alphas.iter().enumerate() {
                        let mut c = if ai + 1 == alphas.len() {
                            std::mem::take(&mut v)
                        } else {
                            let mut c = self.take(len);
                            c.copy_from_slice(&v);
                            c
                        };
                        let noise = match &sd {
                            None => CoefficientNoise::Uniform(sigma),
                            Some(sd) => CoefficientNoise::PerCoefficient(sd),
                        };
                        transform.shrink(&mut c, noise, a as f32);
                        if pre_haar {
                            // the last depth step is undone by the aggregation as it reads
                            transform.inverse_before_depth_haar_unchecked(&mut c, &mut scratch);
                        } else {
                            transform.inverse_unchecked(&mut c, &mut scratch);
                        }
                        out.push(c);
                    }
                    self.give(scratch);
                    if let Some(sd) = sd {
                        self.give(sd);
                    }
                    Ok(out)
                })
                .collect::<Result<_, _>>()?
        };
        let eps = (self.config.tv_epsilon as f32 * sigma).max(1e-6);
        let mut result = Vec::with_capacity(alphas.len());
        for ai in 0..alphas.len() {
            let est = std::mem::take(&mut filtered[0][ai]);
            // the un-shifted average of the two spins and the clip are applied per group, as
            // aggregation reads it
            let spun = filtered.get(1).map(|f| &f[ai][..]);
            let (num, wgt) = if pre_haar {
                aggregate_8x16_haar(&est, spun, clip, h, w, &matches, &self.window, eps)
            } else {
                aggregate(
                    &est,
                    spun,
                    clip,
                    h,
                    w,
                    n,
                    k,
                    &matches,
                    &bi,
                    &self.window,
                    eps,
                )
            };
            self.give(est);
            // back to padded coordinates: padded[(y + t)][(x + t)] ← g-coordinates [y][x]
            let back = |v: &[f32]| roll2(v, h, w, h - t % h, w - t % w);
            result.push((back(&num), back(&wgt)));
        }
        for f in filtered.into_iter().flatten() {
            self.give(f);
        }
        Ok(result)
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

/// Half-sample symmetric index into `0..n`.
fn reflect(i: usize, n: usize) -> usize {
    let m = i % (2 * n);
    if m < n { m } else { 2 * n - 1 - m }
}

/// Pad to `h × w` by mirror reflection at the bottom and right edges.
fn pad_reflect(frame: ArrayView2<'_, f32>, h: usize, w: usize) -> Vec<f32> {
    let mut out = Vec::new();
    pad_reflect_into(frame, h, w, &mut out);
    out
}

/// [`pad_reflect`] into `out` (resized; every value overwritten).
fn pad_reflect_into(frame: ArrayView2<'_, f32>, h: usize, w: usize, out: &mut Vec<f32>) {
    let (h0, w0) = frame.dim();
    out.resize(h * w, 0.0);
    for y in 0..h {
        let sy = reflect(y, h0);
        for x in 0..w {
            out[y * w + x] = frame[[sy, reflect(x, w0)]];
        }
    }
}

/// The [`BlockIndex`] of one translation's matches, built on first use (only the paths for
/// other geometries than the fixed-size ones need it).
struct LazyIndex<'a> {
    m: &'a Matches,
    n: usize,
    h: usize,
    w: usize,
    index: std::sync::OnceLock<BlockIndex>,
}

impl<'a> LazyIndex<'a> {
    fn new(m: &'a Matches, n: usize, h: usize, w: usize) -> Self {
        LazyIndex {
            m,
            n,
            h,
            w,
            index: std::sync::OnceLock::new(),
        }
    }

    fn get(&self) -> &BlockIndex {
        self.index
            .get_or_init(|| BlockIndex::new(self.m, self.n, self.h, self.w))
    }
}

/// Wrapped row and column indices of the `n` pixels of every matched block (tile-major, then
/// block, then pixel), computed once per translation and shared by assembly and aggregation.
#[derive(Debug, Default)]
struct BlockIndex {
    ys: Vec<usize>,
    xs: Vec<usize>,
}

impl BlockIndex {
    fn new(m: &Matches, n: usize, h: usize, w: usize) -> Self {
        let mut index = BlockIndex {
            ys: Vec::with_capacity(m.positions.len() * n),
            xs: Vec::with_capacity(m.positions.len() * n),
        };
        index.fill(m, n, h, w);
        index
    }

    /// Recompute for `m`, reusing the buffers.
    fn fill(&mut self, m: &Matches, n: usize, h: usize, w: usize) {
        let BlockIndex { ys, xs } = self;
        ys.clear();
        xs.clear();
        // positions are inside the frame and n ≤ h, w: one conditional subtraction wraps
        for &(my, mx) in &m.positions {
            let (my, mx) = (my as usize, mx as usize);
            ys.extend((0..n).map(|a| wrap_once(my + a, h)));
            xs.extend((0..n).map(|b| wrap_once(mx + b, w)));
        }
    }

    /// Rows and cols of the blocks of tile `t` (`k·n` each, block-major).
    fn tile(&self, t: usize, kn: usize) -> (&[usize], &[usize]) {
        (
            &self.ys[t * kn..(t + 1) * kn],
            &self.xs[t * kn..(t + 1) * kn],
        )
    }
}

/// `out[y][x] = v[(y + dy) mod h][(x + dx) mod w]` (a circular shift of an image).
fn roll2(v: &[f32], h: usize, w: usize, dy: usize, dx: usize) -> Vec<f32> {
    let mut out = Vec::new();
    roll2_into(v, h, w, dy, dx, &mut out);
    out
}

/// [`roll2`] into `out` (resized; every value overwritten).
fn roll2_into(v: &[f32], h: usize, w: usize, dy: usize, dx: usize, out: &mut Vec<f32>) {
    out.resize(h * w, 0.0);
    let dx = dx % w;
    for y in 0..h {
        let src = &v[((y + dy) % h) * w..((y + dy) % h + 1) * w];
        let dst = &mut out[y * w..(y + 1) * w];
        dst[..w - dx].copy_from_slice(&src[dx..]);
        dst[w - dx..].copy_from_slice(&src[..dx]);
    }
}

/// The frame-sized volume (stored `[row][col][depth]`): slice z holds, at each tile's position,
/// the z-th block matched to it. With `shift` = 1 the volume is written circularly shifted by
/// (1, 1, 1) (the cycle-spinning pass), without a separate copy.
#[allow(clippy::too_many_arguments)]
fn assemble(
    g: &[f32],
    h: usize,
    w: usize,
    n: usize,
    m: &Matches,
    bi: &LazyIndex<'_>,
    vol: &mut [f32],
    shift: usize,
) {
    // the default geometry gets constant loop bounds (unrolled, vectorised)
    if n == 8 && m.k == 16 && h >= n && w >= n {
        assemble_fixed::<8, 16>(g, h, w, m, vol, shift, &mut Vec::new())
    } else {
        assemble_impl(g, h, w, n, m.k, m, bi.get(), vol, shift)
    }
}

/// The `h × w` frame `g` extended periodically by `n − 1` columns (right) and rows (bottom), so
/// that the `n × n` block at any frame position is a plain sub-array of rows `w + n − 1` long.
/// Written into `ext` (resized; every value overwritten).
fn extend_for_blocks(g: &[f32], h: usize, w: usize, n: usize, ext: &mut Vec<f32>) {
    let ew = w + n - 1;
    ext.resize((h + n - 1) * ew, 0.0);
    for (u, row) in ext.chunks_exact_mut(ew).enumerate() {
        let src = &g[(u % h) * w..(u % h + 1) * w];
        row[..w].copy_from_slice(src);
        row[w..].copy_from_slice(&src[..n - 1]);
    }
}

/// [`assemble_fixed`] for 8×8 blocks and 16 per group, followed at every pixel by the Haar
/// step of [`VolumeTransform::leading_depth_haar`] (depths 2o, 2o+1 → `h·(a + b)` at o,
/// `h·(a − b)` at 8 + o), done on whole block rows before they are transposed into depth runs
/// (vertical vector operations instead of shuffles within each run).
fn assemble_8x16_haar(g: &[f32], h: usize, w: usize, m: &Matches, vol: &mut [f32], shift: usize) {
    assemble_8x16_haar_in(g, h, w, m, vol, shift, &mut Vec::new());
}

/// [`assemble_8x16_haar`] with the extended frame's buffer `ext` given.
fn assemble_8x16_haar_in(
    g: &[f32],
    h: usize,
    w: usize,
    m: &Matches,
    vol: &mut [f32],
    shift: usize,
    ext: &mut Vec<f32>,
) {
    const N: usize = 8;
    const K: usize = 16;
    let ew = w + N - 1;
    extend_for_blocks(g, h, w, N, ext);
    let hs = std::f32::consts::FRAC_1_SQRT_2;
    let (ty, tx) = m.tiles;
    for t in 0..ty * tx {
        let (py, px) = ((t / tx) * N, (t % tx) * N);
        let group = m.group(t);
        // the blocks in depth order: with shift 1 the depth index moves by one
        let offs: [usize; K] = std::array::from_fn(|z| {
            let (my, mx) = group[(z + K - shift) % K];
            my as usize * ew + mx as usize
        });
        for a in 0..N {
            let mut lo = [[0f32; N]; K / 2];
            let mut hi = [[0f32; N]; K / 2];
            for o in 0..K / 2 {
                let p: &[f32; N] = ext[offs[2 * o] + a * ew..][..N]
                    .try_into()
                    .expect("N values");
                let q: &[f32; N] = ext[offs[2 * o + 1] + a * ew..][..N]
                    .try_into()
                    .expect("N values");
                for b in 0..N {
                    lo[o][b] = hs * (p[b] + q[b]);
                    hi[o][b] = hs * (p[b] - q[b]);
                }
            }
            let (lo, hi) = (transpose8x8(&lo), transpose8x8(&hi));
            let y = wrap_once(py + a + shift, h);
            for b in 0..N {
                let x = wrap_once(px + b + shift, w);
                let dst = &mut vol[(y * w + x) * K..][..K];
                dst[..N].copy_from_slice(&lo[b]);
                dst[N..].copy_from_slice(&hi[b]);
            }
        }
    }
}

/// `out[j][i] = rows[i][j]` for an 8×8 block.
#[inline(always)]
fn transpose8x8(rows: &[[f32; 8]; 8]) -> [[f32; 8]; 8] {
    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
    {
        use std::arch::x86_64::*;
        let mut out = [[0f32; 8]; 8];
        // SAFETY: AVX2 is enabled for the whole build (the `cfg` above), so the intrinsics can
        // run; every load and store addresses one `[f32; 8]` of `rows` or `out` (8 values).
        unsafe {
            let r: [__m256; 8] = std::array::from_fn(|i| _mm256_loadu_ps(rows[i].as_ptr()));
            let t0 = _mm256_unpacklo_ps(r[0], r[1]);
            let t1 = _mm256_unpackhi_ps(r[0], r[1]);
            let t2 = _mm256_unpacklo_ps(r[2], r[3]);
            let t3 = _mm256_unpackhi_ps(r[2], r[3]);
            let t4 = _mm256_unpacklo_ps(r[4], r[5]);
            let t5 = _mm256_unpackhi_ps(r[4], r[5]);
            let t6 = _mm256_unpacklo_ps(r[6], r[7]);
            let t7 = _mm256_unpackhi_ps(r[6], r[7]);
            let u0 = _mm256_shuffle_ps::<0x44>(t0, t2);
            let u1 = _mm256_shuffle_ps::<0xEE>(t0, t2);
            let u2 = _mm256_shuffle_ps::<0x44>(t1, t3);
            let u3 = _mm256_shuffle_ps::<0xEE>(t1, t3);
            let u4 = _mm256_shuffle_ps::<0x44>(t4, t6);
            let u5 = _mm256_shuffle_ps::<0xEE>(t4, t6);
            let u6 = _mm256_shuffle_ps::<0x44>(t5, t7);
            let u7 = _mm256_shuffle_ps::<0xEE>(t5, t7);
            let v = [
                _mm256_permute2f128_ps::<0x20>(u0, u4),
                _mm256_permute2f128_ps::<0x20>(u1, u5),
                _mm256_permute2f128_ps::<0x20>(u2, u6),
                _mm256_permute2f128_ps::<0x20>(u3, u7),
                _mm256_permute2f128_ps::<0x31>(u0, u4),
                _mm256_permute2f128_ps::<0x31>(u1, u5),
                _mm256_permute2f128_ps::<0x31>(u2, u6),
                _mm256_permute2f128_ps::<0x31>(u3, u7),
            ];
            for (o, x) in out.iter_mut().zip(v) {
                _mm256_storeu_ps(o.as_mut_ptr(), x);
            }
        }
        out
    }
    #[cfg(not(all(target_arch = "x86_64", target_feature = "avx2")))]
    {
        std::array::from_fn(|j| std::array::from_fn(|i| rows[i][j]))
    }
}

/// [`assemble_impl`] for `N × N` blocks and `K` per group: the frame is first extended
/// periodically by `N − 1` rows and cols, so that every row of every block is one plain slice of
/// `N` values, read once per tile row and transposed into the `N` pixels' depth runs.
// a transposition: both indices address arrays
#[allow(clippy::needless_range_loop)]
fn assemble_fixed<const N: usize, const K: usize>(
    g: &[f32],
    h: usize,
    w: usize,
    m: &Matches,
    vol: &mut [f32],
    shift: usize,
    ext: &mut Vec<f32>,
) {
    let ew = w + N - 1;
    extend_for_blocks(g, h, w, N, ext);
    let (ty, tx) = m.tiles;
    for t in 0..ty * tx {
        let (py, px) = ((t / tx) * N, (t % tx) * N);
        let group = m.group(t);
        let offs: [usize; K] = std::array::from_fn(|z| {
            let (my, mx) = group[z];
            my as usize * ew + mx as usize
        });
        for a in 0..N {
            let rows: [&[f32; N]; K] =
                std::array::from_fn(|z| ext[offs[z] + a * ew..][..N].try_into().expect("N values"));
            let y = wrap_once(py + a + shift, h);
            for b in 0..N {
                let x = wrap_once(px + b + shift, w);
                let dst: &mut [f32; K] = (&mut vol[(y * w + x) * K..][..K])
                    .try_into()
                    .expect("K values");
                // with shift 1 the depth index moves by one too
                if shift == 0 {
                    for z in 0..K {
                        dst[z] = rows[z][b];
                    }
                } else {
                    for z in 0..K - 1 {
                        dst[z + 1] = rows[z][b];
                    }
                    dst[0] = rows[K - 1][b];
                }
            }
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn assemble_impl(
    g: &[f32],
    h: usize,
    w: usize,
    n: usize,
    k: usize,
    m: &Matches,
    bi: &BlockIndex,
    vol: &mut [f32],
    shift: usize,
) {
    let mut idx = (Vec::new(), Vec::new());
    assemble_impl_in(g, h, w, n, k, m, bi, vol, shift, &mut idx);
}

/// [`assemble_impl`] with its per-tile index buffers given.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn assemble_impl_in(
    g: &[f32],
    h: usize,
    w: usize,
    n: usize,
    k: usize,
    m: &Matches,
    bi: &BlockIndex,
    vol: &mut [f32],
    shift: usize,
    (roff, col): &mut (Vec<usize>, Vec<usize>),
) {
    let (ty, tx) = m.tiles;
    // per tile, pixel-major: `roff[a][z]` frame offset of row a of block z, `col[b][z]` col b
    // (every entry written for every tile)
    roff.resize(n * k, 0);
    col.resize(n * k, 0);
    for t in 0..ty * tx {
        let (py, px) = ((t / tx) * n, (t % tx) * n);
        let (ys, xs) = bi.tile(t, k * n);
        for z in 0..k {
            for a in 0..n {
                roff[a * k + z] = ys[z * n + a] * w;
                col[a * k + z] = xs[z * n + a];
            }
        }
        for a in 0..n {
            let y = (py + a + shift) % h;
            let ra = &roff[a * k..(a + 1) * k];
            for b in 0..n {
                let cb = &col[b * k..(b + 1) * k];
                let x = (px + b + shift) % w;
                let dst = &mut vol[(y * w + x) * k..(y * w + x + 1) * k];
                // the k values of this pixel, one from each matched block; with shift 1 the
                // depth index moves by one too
                if shift == 0 {
                    for ((v, r), c) in dst.iter_mut().zip(ra).zip(cb) {
                        *v = g[r + c];
                    }
                } else {
                    for ((v, r), c) in dst[1..].iter_mut().zip(ra).zip(cb) {
                        *v = g[r + c];
                    }
                    dst[0] = g[ra[k - 1] + cb[k - 1]];
                }
            }
        }
    }
}

/// `est = (est + unshift(c)) / 2`, where `c` is a volume shifted by (1, 1, 1) (what aggregation
/// does per group, as a whole-volume pass).
#[cfg(test)]
fn average_unshifted(est: &mut [f32], c: &[f32], shape: VolumeShape) {
    let [k, h, w] = shape.dims();
    for y in 0..h {
        let ys = (y + 1) % h;
        for x in 0..w {
            let xs = (x + 1) % w;
            let e = &mut est[(y * w + x) * k..(y * w + x + 1) * k];
            let s = &c[(ys * w + xs) * k..(ys * w + xs + 1) * k];
            let mut out = vec![0f32; k];
            unshift_average_pixel(e, s, false, &mut out);
            e.copy_from_slice(&out);
        }
    }
}

/// One pixel's depth run of the filtered estimate: `out = (e + unshift(s)) / 2` (`s` the run
/// of the (1, 1, 1)-shifted volume at the pixel (y + 1, x + 1), whose depth index is one
/// ahead), then clipped to ≥ 0 if `clip`.
#[inline(always)]
fn unshift_average_pixel(e: &[f32], s: &[f32], clip: bool, out: &mut [f32]) {
    let k = e.len();
    for ((o, ez), sz) in out[..k - 1].iter_mut().zip(&e[..k - 1]).zip(&s[1..]) {
        *o = (*ez + sz) * 0.5;
    }
    out[k - 1] = (e[k - 1] + s[0]) * 0.5;
    if clip {
        for o in out.iter_mut() {
            *o = o.max(0.0);
        }
    }
}

/// 3D total variation of a filtered group stored `[a][b][z]` (row, col within the block, depth):
/// ¼Σ|Δ³ along cols| + ¼Σ|Δ³ along rows| + Σ|Δ along depth|.
#[inline(always)]
fn tv3d(group: &[f32], n: usize, k: usize, acc: &mut [f32]) -> f32 {
    // per-depth partial sums (vectorised over z), added up at the end
    let (acc_xy, acc_z) = acc[..2 * k].split_at_mut(k);
    acc_xy.fill(0.0);
    acc_z.fill(0.0);
    let at = |a: usize, b: usize| &group[(a * n + b) * k..(a * n + b + 1) * k];
    let third = |acc: &mut [f32], p: &[f32], q: &[f32], r: &[f32], s: &[f32]| {
        for z in 0..k {
            acc[z] += (s[z] - 3.0 * r[z] + 3.0 * q[z] - p[z]).abs();
        }
    };
    for a in 0..n {
        for b in 0..n.saturating_sub(3) {
            third(acc_xy, at(a, b), at(a, b + 1), at(a, b + 2), at(a, b + 3));
            third(acc_xy, at(b, a), at(b + 1, a), at(b + 2, a), at(b + 3, a));
        }
        for b in 0..n {
            let g = at(a, b);
            for z in 1..k {
                acc_z[z] += (g[z] - g[z - 1]).abs();
            }
        }
    }
    0.25 * acc_xy.iter().sum::<f32>() + acc_z.iter().sum::<f32>()
}

/// Inverse-TV weighted aggregation of every group at its matched positions. The group is read
/// from `est`, averaged with the un-shifted `spun` volume (the cycle-spinning pass) when given,
/// and clipped to ≥ 0 when `clip`.
#[allow(clippy::too_many_arguments)]
fn aggregate(
    est: &[f32],
    spun: Option<&[f32]>,
    clip: bool,
    h: usize,
    w: usize,
    n: usize,
    k: usize,
    m: &Matches,
    bi: &LazyIndex<'_>,
    window: &[f32],
    eps: f32,
) -> (Vec<f32>, Vec<f32>) {
    if n == 8 && k == 16 && h >= n && w >= n {
        aggregate_fixed::<8, 16>(est, spun, clip, h, w, m, window, eps)
    } else {
        aggregate_impl(est, spun, clip, h, w, n, k, m, bi.get(), window, eps)
    }
}

/// [`aggregate_impl`] for `N × N` blocks and `K` per group (`N ≤ h, w`), with the same
/// arithmetic in the same order: each pixel's depth run is averaged with the un-shifted spun
/// run as one fixed-length vector operation, and block rows and cols are wrapped from the
/// matched positions directly.
#[allow(clippy::too_many_arguments)]
fn aggregate_fixed<const N: usize, const K: usize>(
    est: &[f32],
    spun: Option<&[f32]>,
    clip: bool,
    h: usize,
    w: usize,
    m: &Matches,
    window: &[f32],
    eps: f32,
) -> (Vec<f32>, Vec<f32>) {
    let mut b = AggBuffers::default();
    aggregate_fixed_in::<N, K>(est, spun, clip, h, w, m, window, eps, &mut b);
    (b.tiles.num, b.tiles.wgt)
}

/// [`aggregate_fixed`] into `bufs` (numerator and weight images in `bufs.tiles`).
#[allow(clippy::too_many_arguments)]
fn aggregate_fixed_in<const N: usize, const K: usize>(
    est: &[f32],
    spun: Option<&[f32]>,
    clip: bool,
    h: usize,
    w: usize,
    m: &Matches,
    window: &[f32],
    eps: f32,
    bufs: &mut AggBuffers,
) {
    let AggBuffers { tiles, acc } = bufs;
    // (`tv3d` zeroes the 2K values it uses)
    acc.resize(2 * K, 0.0);
    let fill = |py: usize, px: usize, group: &mut [[f32; K]]| {
        for a in 0..N {
            let y = py + a;
            let src = &est[(y * w + px) * K..][..N * K];
            let dst = &mut group[a * N..(a + 1) * N];
            match spun {
                Some(c) => {
                    let ys = wrap_once(y + 1, h);
                    for (b, (e, o)) in src.chunks_exact(K).zip(dst.iter_mut()).enumerate() {
                        let xs = wrap_once(px + b + 1, w);
                        let base = (ys * w + xs) * K;
                        let e: &[f32; K] = e.try_into().expect("K values");
                        // the spun run's depth index is one ahead (see unshift_average_pixel):
                        // o[z] uses run[z + 1], and o[K − 1] run[0]. The K values from run[1]
                        // are one unaligned vector (its last lane, the next run's first value,
                        // is then replaced); the volume's last run has nothing after it
                        if base + K < c.len() {
                            let sv: &[f32; K] = c[base + 1..][..K].try_into().expect("K values");
                            for z in 0..K {
                                o[z] = (e[z] + sv[z]) * 0.5;
                            }
                        } else {
                            for z in 0..K - 1 {
                                o[z] = (e[z] + c[base + z + 1]) * 0.5;
                            }
                        }
                        o[K - 1] = (e[K - 1] + c[base]) * 0.5;
                        if clip {
                            for v in o.iter_mut() {
                                *v = v.max(0.0);
                            }
                        }
                    }
                }
                None => {
                    for (e, o) in src.chunks_exact(K).zip(dst.iter_mut()) {
                        o.copy_from_slice(e);
                        if clip {
                            for v in o.iter_mut() {
                                *v = v.max(0.0);
                            }
                        }
                    }
                }
            }
        }
    };
    aggregate_tiles_in::<N, K>(
        (h, w),
        m,
        window,
        eps,
        fill,
        |group| tv3d(group, N, K, acc),
        // [a][b][z] → [z][a][b], so each block row is contiguous
        transpose_runs::<K>,
        tiles,
    )
}

/// The buffers of one aggregation: [`TileBuffers`] and the TV accumulators.
#[derive(Debug, Default)]
struct AggBuffers {
    tiles: TileBuffers,
    acc: Vec<f32>,
}

/// The numerator and weight images of one aggregation and its per-group scratch (the group,
/// in pixel and in block order, and its weights).
#[derive(Debug, Default)]
struct TileBuffers {
    num: Vec<f32>,
    wgt: Vec<f32>,
    group: Vec<f32>,
    gt: Vec<f32>,
    ww: Vec<f32>,
}

/// The tile loop of the fixed-size aggregations: for every reference tile (top-left `py, px`)
/// `fill` writes its group (`[a][b]`, runs of `K`), `tv` gives the group's total variation and
/// `order` puts it in block order (`[z][a][b]`); the group is then weighted by
/// `window / (TV + ε)` and added in at its matched positions. The images and scratch are
/// `bufs` (the images zeroed first; the scratch is overwritten for every group).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn aggregate_tiles_in<const N: usize, const K: usize>(
    (h, w): (usize, usize),
    m: &Matches,
    window: &[f32],
    eps: f32,
    mut fill: impl FnMut(usize, usize, &mut [[f32; K]]),
    mut tv: impl FnMut(&[f32]) -> f32,
    mut order: impl FnMut(&[[f32; K]], &mut [f32]),
    bufs: &mut TileBuffers,
) {
    let TileBuffers {
        num,
        wgt,
        group,
        gt,
        ww,
    } = bufs;
    num.clear();
    num.resize(h * w, 0.0);
    wgt.clear();
    wgt.resize(h * w, 0.0);
    let (ty, tx) = m.tiles;
    group.resize(N * N * K, 0.0);
    let group: &mut [[f32; K]] = group.as_chunks_mut::<K>().0;
    gt.resize(K * N * N, 0.0);
    ww.resize(N * N, 0.0);
    for t in 0..ty * tx {
        fill((t / tx) * N, (t % tx) * N, group);
        let wt = 1.0 / (tv(group.as_flattened()) + eps);
        for (o, &wv) in ww.iter_mut().zip(window) {
            *o = wt * wv;
        }
        order(group, gt);
        scatter_group::<N>(m.group(t), gt, ww, (h, w), num, wgt);
    }
}

/// `i mod len` for `i < 2·len`.
#[inline(always)]
fn wrap_once(i: usize, len: usize) -> usize {
    if i >= len { i - len } else { i }
}

/// Add one filtered group back into the aggregation images: block `z` of `gt` (`[z][a][b]`,
/// rows contiguous) at its matched position `group[z]`, weighted by `ww` (`[a][b]`), with
/// periodic wrap; `num += ww·block`, `wgt += ww`.
#[inline(always)]
#[allow(clippy::needless_range_loop)]
fn scatter_group<const N: usize>(
    group: &[(u32, u32)],
    gt: &[f32],
    ww: &[f32],
    (h, w): (usize, usize),
    num: &mut [f32],
    wgt: &mut [f32],
) {
    for (z, &(my, mx)) in group.iter().enumerate() {
        let (my, mx) = (my as usize, mx as usize);
        let contiguous = mx + N <= w;
        for a in 0..N {
            let row = wrap_once(my + a, h) * w;
            let win: &[f32; N] = ww[a * N..][..N].try_into().expect("N values");
            let blk: &[f32; N] = gt[(z * N + a) * N..][..N].try_into().expect("N values");
            if contiguous {
                let o: &mut [f32; N] = (&mut num[row + mx..][..N]).try_into().expect("N values");
                for b in 0..N {
                    o[b] += win[b] * blk[b];
                }
                let o: &mut [f32; N] = (&mut wgt[row + mx..][..N]).try_into().expect("N values");
                for b in 0..N {
                    o[b] += win[b];
                }
            } else {
                for b in 0..N {
                    let i = row + wrap_once(mx + b, w);
                    num[i] += win[b] * blk[b];
                    wgt[i] += win[b];
                }
            }
        }
    }
}

/// [`aggregate_fixed`] for 8×8 blocks and 16 per group, on volumes whose depth runs still have
/// the Haar step of [`VolumeTransform::leading_depth_haar`] (as
/// `inverse_before_depth_haar_unchecked` leaves them): each run is synthesised here, with the
/// arithmetic of the transform's own last step, into its even depths (`h·(s + d)`) and odd
/// depths (`h·(s − d)`), which the group keeps apart (`[even | odd]`): the cycle-spin average of
/// depth z with the spun depth z + 1 is then a vertical operation, and the TV and the
/// transposition read that order. Same results as the synthesis followed by [`aggregate_fixed`].
#[allow(clippy::too_many_arguments)]
fn aggregate_8x16_haar(
    est: &[f32],
    spun: Option<&[f32]>,
    clip: bool,
    h: usize,
    w: usize,
    m: &Matches,
    window: &[f32],
    eps: f32,
) -> (Vec<f32>, Vec<f32>) {
    let mut b = TileBuffers::default();
    aggregate_8x16_haar_in(est, spun, clip, h, w, m, window, eps, &mut b);
    (b.num, b.wgt)
}

/// [`aggregate_8x16_haar`] into `bufs`.
#[allow(clippy::too_many_arguments)]
fn aggregate_8x16_haar_in(
    est: &[f32],
    spun: Option<&[f32]>,
    clip: bool,
    h: usize,
    w: usize,
    m: &Matches,
    window: &[f32],
    eps: f32,
    bufs: &mut TileBuffers,
) {
    const N: usize = 8;
    const K: usize = 16;
    const H: usize = K / 2;
    let hs = std::f32::consts::FRAC_1_SQRT_2;
    let fill = |py: usize, px: usize, group: &mut [[f32; K]]| {
        for a in 0..N {
            let y = py + a;
            let src = &est[(y * w + px) * K..][..N * K];
            let ys = wrap_once(y + 1, h);
            for (b, (e, o)) in src
                .chunks_exact(K)
                .zip(group[a * N..].iter_mut())
                .enumerate()
            {
                let (el, eh) = e.split_at(H);
                let el: &[f32; H] = el.try_into().expect("H values");
                let eh: &[f32; H] = eh.try_into().expect("H values");
                // even and odd depths of this pixel's run
                let mut ev = [0f32; H];
                let mut od = [0f32; H];
                for i in 0..H {
                    ev[i] = hs * (el[i] + eh[i]);
                    od[i] = hs * (el[i] - eh[i]);
                }
                if let Some(c) = spun {
                    // spun depth z + 1: its odd depths for z = 2i, its even depths i + 1
                    // (mod H) for z = 2i + 1
                    let xs = wrap_once(px + b + 1, w);
                    let base = (ys * w + xs) * K;
                    let sl: &[f32; H] = c[base..][..H].try_into().expect("H values");
                    let sh: &[f32; H] = c[base + H..][..H].try_into().expect("H values");
                    let last = (od[H - 1] + hs * (sl[0] + sh[0])) * 0.5;
                    for i in 0..H {
                        ev[i] = (ev[i] + hs * (sl[i] - sh[i])) * 0.5;
                    }
                    if base + K < c.len() {
                        // from one value on: lane H − 1 (the next run's value) is replaced
                        let s1: &[f32; H] = c[base + 1..][..H].try_into().expect("H values");
                        let s2: &[f32; H] = c[base + H + 1..][..H].try_into().expect("H values");
                        for i in 0..H {
                            od[i] = (od[i] + hs * (s1[i] + s2[i])) * 0.5;
                        }
                    } else {
                        for i in 0..H - 1 {
                            od[i] = (od[i] + hs * (sl[i + 1] + sh[i + 1])) * 0.5;
                        }
                    }
                    od[H - 1] = last;
                }
                if clip {
                    for i in 0..H {
                        ev[i] = ev[i].max(0.0);
                        od[i] = od[i].max(0.0);
                    }
                }
                o[..H].copy_from_slice(&ev);
                o[H..].copy_from_slice(&od);
            }
        }
    };
    // [a][b][even | odd] → [z][a][b]
    let order = |group: &[[f32; K]], gt: &mut [f32]| {
        for (a, row) in group.chunks_exact(N).enumerate() {
            for half in 0..2 {
                let blk: [[f32; 8]; 8] = std::array::from_fn(|b| {
                    row[b][half * H..half * H + H].try_into().expect("8 values")
                });
                let tr = transpose8x8(&blk);
                for (i, v) in tr.iter().enumerate() {
                    let z = 2 * i + half;
                    gt[(z * N + a) * N..][..N].copy_from_slice(v);
                }
            }
        }
    };
    aggregate_tiles_in::<N, K>(
        (h, w),
        m,
        window,
        eps,
        fill,
        |group| tv3d_split(group, N),
        order,
        bufs,
    )
}

/// [`tv3d`] of a group of `n × n` runs of 16 that hold the even depths, then the odd ones
/// (`[even | odd]`, see [`aggregate_8x16_haar`]): the same sums in the same order.
#[inline(always)]
fn tv3d_split(group: &[f32], n: usize) -> f32 {
    const K: usize = 16;
    const H: usize = K / 2;
    // lanes in the group's order: lane z/2 holds even depth z, lane H + z/2 odd depth z
    let mut acc_xy = [0f32; K];
    // depth differences at z = 2i + 1 (odd − even) and z = 2i, i ≥ 1 (even − previous odd);
    // lane 0 of `acc_e` (z = 0) stays 0, as in `tv3d`
    let mut acc_o = [0f32; H];
    let mut acc_e = [0f32; H];
    let at = |a: usize, b: usize| -> &[f32; K] {
        group[(a * n + b) * K..][..K].try_into().expect("K values")
    };
    #[inline(always)]
    fn third(acc: &mut [f32; 16], p: &[f32; 16], q: &[f32; 16], r: &[f32; 16], s: &[f32; 16]) {
        for z in 0..16 {
            acc[z] += (s[z] - 3.0 * r[z] + 3.0 * q[z] - p[z]).abs();
        }
    }
    for a in 0..n {
        for b in 0..n.saturating_sub(3) {
            third(
                &mut acc_xy,
                at(a, b),
                at(a, b + 1),
                at(a, b + 2),
                at(a, b + 3),
            );
            third(
                &mut acc_xy,
                at(b, a),
                at(b + 1, a),
                at(b + 2, a),
                at(b + 3, a),
            );
        }
        for b in 0..n {
            let (ev, od) = at(a, b).split_at(H);
            for i in 0..H {
                acc_o[i] += (od[i] - ev[i]).abs();
            }
            for i in 1..H {
                acc_e[i] += (ev[i] - od[i - 1]).abs();
            }
        }
    }
    let xy = (0..K)
        .map(|z| acc_xy[if z % 2 == 0 { z / 2 } else { H + z / 2 }])
        .sum::<f32>();
    let zs = (0..K)
        .map(|z| {
            if z % 2 == 0 {
                acc_e[z / 2]
            } else {
                acc_o[z / 2]
            }
        })
        .sum::<f32>();
    0.25 * xy + zs
}

/// `out[z·P + p] = runs[p][z]` for the `P = runs.len()` depth runs of a group.
fn transpose_runs<const K: usize>(runs: &[[f32; K]], out: &mut [f32]) {
    let p = runs.len();
    if K == 16 && p == 64 {
        // 8×8 groups: blocks of 8 runs × 8 depths
        for (a, row) in runs.chunks_exact(8).enumerate() {
            for zh in 0..2 {
                let blk: [[f32; 8]; 8] = std::array::from_fn(|b| {
                    row[b][zh * 8..zh * 8 + 8].try_into().expect("8 values")
                });
                let t = transpose8x8(&blk);
                for (i, v) in t.iter().enumerate() {
                    out[(zh * 8 + i) * 64 + a * 8..][..8].copy_from_slice(v);
                }
            }
        }
        return;
    }
    for (ab, g) in runs.iter().enumerate() {
        for (z, v) in g.iter().enumerate() {
            out[z * p + ab] = *v;
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn aggregate_impl(
    est: &[f32],
    spun: Option<&[f32]>,
    clip: bool,
    h: usize,
    w: usize,
    n: usize,
    k: usize,
    m: &Matches,
    bi: &BlockIndex,
    window: &[f32],
    eps: f32,
) -> (Vec<f32>, Vec<f32>) {
    let mut b = AggBuffers::default();
    aggregate_impl_in(est, spun, clip, h, w, n, k, m, bi, window, eps, &mut b);
    (b.tiles.num, b.tiles.wgt)
}

/// [`aggregate_impl`] into `bufs` (the images zeroed first, the scratch overwritten per group).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn aggregate_impl_in(
    est: &[f32],
    spun: Option<&[f32]>,
    clip: bool,
    h: usize,
    w: usize,
    n: usize,
    k: usize,
    m: &Matches,
    bi: &BlockIndex,
    window: &[f32],
    eps: f32,
    bufs: &mut AggBuffers,
) {
    let AggBuffers {
        tiles:
            TileBuffers {
                num,
                wgt,
                group,
                gt,
                ww,
            },
        acc,
    } = bufs;
    num.clear();
    num.resize(h * w, 0.0);
    wgt.clear();
    wgt.resize(h * w, 0.0);
    let (ty, tx) = m.tiles;
    group.resize(k * n * n, 0.0);
    gt.resize(k * n * n, 0.0);
    ww.resize(n * n, 0.0);
    acc.resize(2 * k, 0.0);
    for t in 0..ty * tx {
        let (py, px) = ((t / tx) * n, (t % tx) * n);
        for a in 0..n {
            let y = py + a;
            let src = &est[(y * w + px) * k..(y * w + px + n) * k];
            let dst = &mut group[a * n * k..(a + 1) * n * k];
            match spun {
                Some(c) => {
                    let ys = if y + 1 == h { 0 } else { y + 1 };
                    for (b, (e, o)) in src.chunks_exact(k).zip(dst.chunks_exact_mut(k)).enumerate()
                    {
                        let xs = if px + b + 1 == w { 0 } else { px + b + 1 };
                        let s = &c[(ys * w + xs) * k..(ys * w + xs + 1) * k];
                        unshift_average_pixel(e, s, clip, o);
                    }
                }
                None => {
                    dst.copy_from_slice(src);
                    if clip {
                        for o in dst.iter_mut() {
                            *o = o.max(0.0);
                        }
                    }
                }
            }
        }
        let wt = 1.0 / (tv3d(group, n, k, acc) + eps);
        for (o, &wv) in ww.iter_mut().zip(window) {
            *o = wt * wv;
        }
        // [a][b][z] → [z][a][b], so each block row is contiguous
        for (ab, g) in group.chunks_exact(k).enumerate() {
            for (z, v) in g.iter().enumerate() {
                gt[z * n * n + ab] = *v;
            }
        }
        let (ys, xs) = bi.tile(t, k * n);
        for z in 0..k {
            let x0 = xs[z * n];
            let contiguous = x0 + n <= w;
            for a in 0..n {
                let row = ys[z * n + a] * w;
                let win = &ww[a * n..(a + 1) * n];
                let blk = &gt[(z * n + a) * n..(z * n + a + 1) * n];
                if contiguous {
                    for ((o, &wv), &v) in num[row + x0..row + x0 + n].iter_mut().zip(win).zip(blk) {
                        *o += wv * v;
                    }
                    for (o, &wv) in wgt[row + x0..row + x0 + n].iter_mut().zip(win) {
                        *o += wv;
                    }
                } else {
                    for b in 0..n {
                        let i = row + xs[z * n + b];
                        num[i] += win[b] * blk[b];
                        wgt[i] += win[b];
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tv_of_constant_and_ramp_is_zero_in_plane() {
        let (n, k) = (8, 4);
        let group = |f: &dyn Fn(usize, usize, usize) -> f32| -> Vec<f32> {
            let mut g = vec![0f32; k * n * n];
            for a in 0..n {
                for b in 0..n {
                    for z in 0..k {
                        g[(a * n + b) * k + z] = f(a, b, z);
                    }
                }
            }
            g
        };
        let mut acc = vec![0f32; 2 * k];
        assert_eq!(tv3d(&group(&|_, _, _| 3.0), n, k, &mut acc), 0.0);
        // quadratic ramps have zero third differences
        assert_eq!(
            tv3d(&group(&|_, b, _| (b as f32).powi(2)), n, k, &mut acc),
            0.0
        );
        assert_eq!(
            tv3d(&group(&|a, _, _| (a as f32).powi(2)), n, k, &mut acc),
            0.0
        );
        // a cubic along cols costs |Δ³| = 6 at each of the n·(n−3)·k places, times ¼
        let c = tv3d(&group(&|_, b, _| (b as f32).powi(3)), n, k, &mut acc);
        assert!(
            (c - 0.25 * 6.0 * (n * (n - 3) * k) as f32).abs() < 1e-3,
            "{c}"
        );
        // a step along depth costs its size times the slice area
        let s = tv3d(
            &group(&|_, _, z| if z >= 1 { 1.0 } else { 0.0 }),
            n,
            k,
            &mut acc,
        );
        assert!((s - (n * n) as f32).abs() < 1e-4);
    }

    #[test]
    fn fixed_size_assembly_equals_the_generic_one() {
        // 16 blocks per tile, many wrapping at the bottom and right edges
        let (h, w, n, k) = (16, 24, 8, 16);
        let g: Vec<f32> = (0..h * w).map(|i| (i * 7 % 23) as f32 - 3.5).collect();
        let positions = (0..(h / n) * (w / n) * k)
            .map(|i| (((i * 5) % h) as u32, ((i * 11 + 3) % w) as u32))
            .collect();
        let m = Matches {
            k,
            tiles: (h / n, w / n),
            positions,
        };
        let bi = LazyIndex::new(&m, n, h, w);
        for shift in [0, 1] {
            let mut fast = vec![0f32; h * w * k];
            let mut generic = vec![1f32; h * w * k];
            assemble(&g, h, w, n, &m, &bi, &mut fast, shift);
            assemble_impl(&g, h, w, n, k, &m, bi.get(), &mut generic, shift);
            assert_eq!(fast, generic, "shift {shift}");
        }
    }

    #[test]
    fn assembly_with_the_depth_haar_step_equals_assembly_then_the_step() {
        let (h, w, n, k) = (16, 24, 8, 16);
        let g: Vec<f32> = (0..h * w)
            .map(|i| (i * 7 % 23) as f32 * 0.61 - 3.5)
            .collect();
        let positions = (0..(h / n) * (w / n) * k)
            .map(|i| (((i * 5) % h) as u32, ((i * 11 + 3) % w) as u32))
            .collect();
        let m = Matches {
            k,
            tiles: (h / n, w / n),
            positions,
        };
        let bi = LazyIndex::new(&m, n, h, w);
        let hs = std::f32::consts::FRAC_1_SQRT_2;
        for shift in [0, 1] {
            let mut fused = vec![0f32; h * w * k];
            let mut plain = vec![1f32; h * w * k];
            assemble_8x16_haar(&g, h, w, &m, &mut fused, shift);
            assemble_impl(&g, h, w, n, k, &m, bi.get(), &mut plain, shift);
            for run in plain.chunks_exact_mut(k) {
                let x = run.to_vec();
                for o in 0..k / 2 {
                    run[o] = hs * (x[2 * o] + x[2 * o + 1]);
                    run[k / 2 + o] = hs * (x[2 * o] - x[2 * o + 1]);
                }
            }
            assert_eq!(fused, plain, "shift {shift}");
        }
        // and the transform's forward from there equals the whole forward
        let shape = VolumeShape {
            depth: k,
            rows: h,
            cols: w,
        };
        let plan = tetrad_bases::BasisKind::Bior15
            .build(n, 3, 3)
            .plan(shape)
            .unwrap();
        assert!(plan.leading_depth_haar());
        let mut raw = vec![0f32; shape.len()];
        assemble_impl(&g, h, w, n, k, &m, bi.get(), &mut raw, 0);
        let mut pre = vec![0f32; shape.len()];
        assemble_8x16_haar(&g, h, w, &m, &mut pre, 0);
        let mut scratch = Vec::new();
        plan.forward_unchecked(&mut raw, &mut scratch);
        plan.forward_after_depth_haar_unchecked(&mut pre, &mut scratch);
        assert_eq!(raw, pre);
        // the inverse without its last depth step, then that step, is the whole inverse
        let mut whole = raw.clone();
        plan.inverse_unchecked(&mut whole, &mut scratch);
        plan.inverse_before_depth_haar_unchecked(&mut pre, &mut scratch);
        for run in pre.chunks_exact_mut(k) {
            let x = run.to_vec();
            for o in 0..k / 2 {
                run[2 * o] = hs * (x[o] + x[k / 2 + o]);
                run[2 * o + 1] = hs * (x[o] - x[k / 2 + o]);
            }
        }
        assert_eq!(whole, pre);
    }

    #[test]
    fn fixed_size_aggregation_equals_the_generic_one() {
        // blocks wrapping at the bottom and right edges, negative values (clip), both spins
        let (h, w, n, k) = (16, 24, 8, 16);
        let positions = (0..(h / n) * (w / n) * k)
            .map(|i| (((i * 5) % h) as u32, ((i * 11 + 3) % w) as u32))
            .collect();
        let m = Matches {
            k,
            tiles: (h / n, w / n),
            positions,
        };
        let vol = |seed: usize| -> Vec<f32> {
            (0..h * w * k)
                .map(|i| ((i * 7 + seed) % 29) as f32 * 0.37 - 2.0)
                .collect()
        };
        let (est, spun) = (vol(1), vol(5));
        let window: Vec<f32> = (0..n * n).map(|i| 0.2 + (i % 5) as f32 * 0.1).collect();
        let bi = LazyIndex::new(&m, n, h, w);
        for s in [None, Some(&spun[..])] {
            for clip in [false, true] {
                let fast = aggregate(&est, s, clip, h, w, n, k, &m, &bi, &window, 0.3);
                let generic = aggregate_impl(&est, s, clip, h, w, n, k, &m, bi.get(), &window, 0.3);
                assert_eq!(fast, generic, "spun {} clip {clip}", s.is_some());
            }
        }
        // volumes that still carry the depth Haar step, synthesised as they are read
        let hs = std::f32::consts::FRAC_1_SQRT_2;
        let haar = |v: &[f32]| -> Vec<f32> {
            let mut out = v.to_vec();
            for (run, src) in out.chunks_exact_mut(k).zip(v.chunks_exact(k)) {
                for o in 0..k / 2 {
                    run[o] = hs * (src[2 * o] + src[2 * o + 1]);
                    run[k / 2 + o] = hs * (src[2 * o] - src[2 * o + 1]);
                }
            }
            out
        };
        // the reference: the runs synthesised back exactly as the transform's last step does
        let synth = |c: &[f32]| -> Vec<f32> {
            let mut out = c.to_vec();
            for (run, src) in out.chunks_exact_mut(k).zip(c.chunks_exact(k)) {
                for o in 0..k / 2 {
                    run[2 * o] = hs * (src[o] + src[k / 2 + o]);
                    run[2 * o + 1] = hs * (src[o] - src[k / 2 + o]);
                }
            }
            out
        };
        let (ce, cs) = (haar(&est), haar(&spun));
        let (se, ss) = (synth(&ce), synth(&cs));
        for s in [None, Some((&cs[..], &ss[..]))] {
            for clip in [false, true] {
                let fused = aggregate_8x16_haar(&ce, s.map(|p| p.0), clip, h, w, &m, &window, 0.3);
                let plain = aggregate(&se, s.map(|p| p.1), clip, h, w, n, k, &m, &bi, &window, 0.3);
                assert_eq!(fused, plain, "spun {} clip {clip}", s.is_some());
            }
        }
    }

    #[test]
    fn cycle_spin_assembly_and_unshift_are_inverse() {
        // a fake one-tile frame: the volume of shift 1 averaged back onto shift 0 is unchanged
        let (h, w, n, k) = (8, 8, 8, 4);
        let g: Vec<f32> = (0..h * w).map(|i| i as f32).collect();
        let m = Matches {
            k,
            tiles: (1, 1),
            positions: vec![(0, 0), (1, 2), (3, 5), (7, 7)],
        };
        let shape = VolumeShape {
            depth: k,
            rows: h,
            cols: w,
        };
        let mut v0 = vec![0f32; shape.len()];
        let mut v1 = vec![0f32; shape.len()];
        let bi = LazyIndex::new(&m, n, h, w);
        assemble(&g, h, w, n, &m, &bi, &mut v0, 0);
        assemble(&g, h, w, n, &m, &bi, &mut v1, 1);
        assert_ne!(v0, v1);
        // voxel (z, y, x) of the plain volume sits at (z+1, y+1, x+1) in the shifted one
        assert_eq!(v1[(w + 1) * k + 1], v0[0]);
        let mut e = v0.clone();
        average_unshifted(&mut e, &v1, shape);
        assert_eq!(e, v0);
        let r = roll2(&g, h, w, 3, 5);
        assert_eq!(roll2(&r, h, w, h - 3, w - 5), g);
        assert_eq!(r[0], g[3 * w + 5]);
    }
}
