//! The orchestration of one frame (§2.1, G-BM3D, stage 6 with stages 1–5 inside): the padded
//! frame is translated by each of the config's translations (0, N/4, N/2); each translation is
//! block-matched ([`crate::matching`]), assembled into the group volume (and its cycle-spin
//! shift), transformed, hard-thresholded and inverted, and aggregated; the numerator and weight
//! images of the translations are rolled back and summed in translation order, then divided.
//! [`Denoiser::filter_checked`] runs the translations in parallel (and several α at once);
//! [`Denoiser::filter_into`] is the same arithmetic on the calling thread with reused buffers.

use ndarray::{Array2, ArrayView2, ArrayViewMut2};
use tetrad_bases::CoefficientNoise;

use super::aggregation::{
    AggBuffers, aggregate, aggregate_8x16_haar, aggregate_8x16_haar_in, aggregate_fixed_in,
    aggregate_impl_in,
};
use super::assembly::{
    LazyIndex, assemble, assemble_8x16_haar, assemble_8x16_haar_from_ext, assemble_fixed_from_ext,
    assemble_impl_in, extend_for_blocks, extend_stack_for_blocks, pad_reflect, pad_reflect_into,
    roll2, roll2_into,
};
use super::{Denoiser, FramePlan, MatchReuse, Workspace};
use crate::DenoiseError;
use crate::config::PupilTransform;
use crate::matching::Matches;
use crate::noise::FrameNoise;
use crate::pupils;

/// Numerator and weight images of one translation, for one α.
type NumWeight = (Vec<f32>, Vec<f32>);

impl Denoiser {
    /// [`Denoiser::filter_checked`] for one α, white noise of σ `sigma` and the frame pupils,
    /// on the calling thread with the buffers of `ws`, into `out`: the same arithmetic in the
    /// same order (translations summed in order).
    pub(super) fn filter_into(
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
        ws.single_path = true;
        pad_reflect_into(frame, h, w, &mut ws.padded);
        if ws.reuse != MatchReuse::Reuse {
            plan.matcher
                .norm_map_into(&ws.padded, &mut ws.match_scratch, &mut ws.norms);
        }
        if ws.reuse != MatchReuse::Off {
            ws.kept.resize_with(self.shifts.len(), Default::default);
        }
        for acc in [&mut ws.num, &mut ws.wgt] {
            acc.clear();
            acc.resize(h * w, 0.0);
        }
        for (ti, &t) in self.shifts.iter().enumerate() {
            if ws.only_translation.is_some_and(|o| o != ti) {
                continue;
            }
            self.one_translation_into(&plan, ti, t, sigma, clip, alpha, ws)?;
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
    #[allow(clippy::too_many_arguments)]
    fn one_translation_into(
        &self,
        plan: &FramePlan,
        ti: usize,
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
        match ws.reuse {
            // the matches kept from the last refresh (swapped in, swapped back below)
            MatchReuse::Reuse => std::mem::swap(&mut ws.matches, &mut ws.kept[ti]),
            MatchReuse::Off | MatchReuse::Refresh => {
                roll2_into(&ws.norms, h, w, t, t, &mut ws.g_norms);
                match (ws.temporal, &plan.temporal_matcher) {
                    (Some((l, p)), Some(tm)) => {
                        let (g, gn, sc) = (&ws.g, &ws.g_norms, &mut ws.match_scratch);
                        tm.match_frame_into(g, gn, sc, &mut ws.spatial);
                        expand_temporal(&ws.spatial, l, p, k, h + n - 1, &mut ws.matches);
                    }
                    _ => plan.matcher.match_frame_into(
                        &ws.g,
                        &ws.g_norms,
                        &mut ws.match_scratch,
                        &mut ws.matches,
                    ),
                }
            }
        }
        let fixed = n == 8 && k == 16 && h >= n && w >= n;
        // spatio-temporal groups: the earlier frames, translated like this one, stacked below it
        let temporal = ws.temporal.is_some() && fixed;
        if temporal {
            let l = ws.history.len();
            ws.history_g.resize_with(l, Vec::new);
            for (src, dst) in ws.history.iter().zip(ws.history_g.iter_mut()) {
                roll2_into(src, h, w, t, t, dst);
            }
            extend_stack_for_blocks(&ws.g, &ws.history_g, h, w, n, &mut ws.ext);
        }
        if !fixed {
            ws.index.fill(&ws.matches, n, h, w);
        }
        let transform = plan.transform(t);
        let len = transform.shape().len();
        let pre_haar = transform.leading_depth_haar() && fixed;
        let spins = if self.config.cycle_spin { 2 } else { 1 };
        if fixed && !temporal {
            // the extended frame, once for both spins (the stack of frames when temporal)
            extend_for_blocks(&ws.g, h, w, n, &mut ws.ext);
        }
        // the spins one after the other on the calling thread (on two threads of a pool,
        // `rayon::join`, they took longer: 0.25 → 0.29 ms per frame in the loop mode, 2 cores)
        for spin in 0..spins {
            let v = &mut ws.volumes[spin];
            v.resize(len, 0.0);
            if pre_haar {
                assemble_8x16_haar_from_ext(&ws.ext, h, w, &ws.matches, v, spin);
            } else if fixed {
                assemble_fixed_from_ext::<8, 16>(&ws.ext, h, w, &ws.matches, v, spin);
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
        if ws.reuse != MatchReuse::Off {
            // keep this translation's matches (a refresh) or give them back (a reuse)
            std::mem::swap(&mut ws.matches, &mut ws.kept[ti]);
        }
        Ok(())
    }

    /// [`Denoiser::denoise_alphas`] on a frame already validated by [`check_frame`].
    ///
    /// [`check_frame`]: super::check_frame
    pub(super) fn filter_checked(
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

/// The spatio-temporal groups of `spatial` (per tile, `k − p·l` matches of the current frame,
/// the reference first): the first `p` positions each with its blocks in the current frame and
/// the `l` earlier ones (position-major: current, 1 frame back, …), then the remaining spatial
/// matches of the current frame; `k` blocks per group. A block of earlier frame `i` (1-based)
/// is addressed at row `y + i·stride` (`stride` = the extended frame's rows, see
/// `extend_stack_for_blocks`).
pub(super) fn expand_temporal(
    spatial: &Matches,
    l: usize,
    p: usize,
    k: usize,
    stride: usize,
    out: &mut Matches,
) {
    let s = spatial.k;
    debug_assert_eq!(s + p * l, k);
    let (ty, tx) = spatial.tiles;
    out.k = k;
    out.tiles = (ty, tx);
    out.positions.clear();
    for t in 0..ty * tx {
        let g = spatial.group(t);
        for &(y, x) in &g[..p] {
            for i in 0..=l {
                out.positions.push((y + (i * stride) as u32, x));
            }
        }
        out.positions.extend_from_slice(&g[p..]);
    }
}
