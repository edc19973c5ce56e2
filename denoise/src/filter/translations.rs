//! The one filter path (§2.1, G-BM3D, stage 6 with stages 1–5 inside): the padded frame is
//! translated by each requested translation (0, N/4, N/2); each translation is block-matched
//! ([`crate::matching`]) or takes its kept matches, assembled into the group volume (and its
//! cycle-spin shift), transformed, hard-thresholded at every α and inverted, and aggregated;
//! the numerator and weight images of the translations are rolled back and summed in
//! translation order, then divided. [`Denoiser::filter`] runs it for a [`FilterRequest`] with
//! the buffers of a [`Scratch`], on the calling thread or the rayon pool (the same bits), with
//! the kernels the [`FramePlan`] chose.

use std::sync::Mutex;

use ndarray::{ArrayView2, ArrayViewMut2};
use tetrad_bases::learned::{FrameKl, PixelNoise};
use tetrad_bases::{CoefficientNoise, VolumeTransform};

use super::Denoiser;
use super::aggregation::{
    AggWeights, Filtered, aggregate_8x16_haar, aggregate_fixed, aggregate_generic,
};
use super::assembly::{
    assemble_8x16_haar_from_ext, assemble_fixed_from_ext, assemble_generic, extend_for_blocks,
    extend_stack_for_blocks, pad_reflect_into, roll2_into,
};
use super::plan::{FramePlan, TranslationPlan, VolumePath};
use super::request::{
    FilterRequest, MatchSlot, MatchSource, NoiseLevel, Parallelism, Temporal, check_levels,
};
use super::scratch::{Scratch, ScratchNeeds, SpinScratch, TranslationScratch, give, take};
use crate::DenoiseError;
use crate::matching::Matches;

/// The per-frame inputs every translation reads.
struct FrameInputs<'a> {
    plan: &'a FramePlan,
    padded: &'a [f32],
    norms: &'a [f32],
    /// The padded variance (a variance map).
    variance: Option<&'a [f32]>,
    alphas: &'a [f64],
    sigma: f32,
    clip: bool,
    temporal: Option<Temporal<'a>>,
    parallelism: Parallelism,
    /// The pool of the transforms' scratch.
    transforms: &'a Mutex<Vec<Vec<f32>>>,
    /// The Wiener stage: the padded pilot (the first stage's estimate), which block matching
    /// reads and whose coefficients set the weights.
    pilot: Option<&'a [f32]>,
}

/// What both cycle spins of one translation read.
struct SpinInputs<'a> {
    tp: &'a TranslationPlan,
    g: &'a [f32],
    ext: &'a [f32],
    g_var: &'a [f32],
    var_ext: &'a [f32],
    matches: &'a Matches,
    index: &'a super::assembly::BlockIndex,
    /// The Wiener stage: the translated pilot and it extended (fixed paths).
    pilot: Option<(&'a [f32], &'a [f32])>,
}

impl Denoiser {
    /// The filter path: `frame` (checked, bad pixels replaced, in the filter's channels) filtered
    /// as `request` asks, with the buffers of `scratch`, into `outs` (one per α, frame shape).
    pub(super) fn filter(
        &self,
        frame: ArrayView2<'_, f32>,
        request: FilterRequest<'_>,
        scratch: &mut Scratch,
        outs: &mut [ArrayViewMut2<'_, f32>],
    ) -> Result<(), DenoiseError> {
        check_levels(request.noise.sigma(), request.alphas)?;
        if let Some(kl) = &self.frame_kl {
            return self.filter_frame_kl(kl, frame, &request, outs);
        }
        if !self.config.wiener {
            return self.filter_stage(frame, request, None, scratch, outs);
        }
        // BM3D's two stages, per α: the first stage (as asked) into the pilot, then the Wiener
        // stage on the pilot's fresh matches
        let FilterRequest {
            alphas,
            noise,
            clip,
            translations,
            matches,
            temporal,
            parallelism,
        } = request;
        let (h0, w0) = frame.dim();
        let mut pilot = std::mem::take(&mut scratch.pilot);
        pilot.clear();
        pilot.resize(h0 * w0, 0.0);
        let mut first = Some(matches);
        let mut run = || -> Result<(), DenoiseError> {
            for (i, out) in outs.iter_mut().enumerate().take(alphas.len()) {
                let alpha = std::slice::from_ref(&alphas[i]);
                let stage = |matches, temporal| FilterRequest {
                    alphas: alpha,
                    noise,
                    clip,
                    translations,
                    matches,
                    temporal,
                    parallelism,
                };
                let m = first.take().unwrap_or(MatchSource::Fresh);
                let pv = ArrayViewMut2::from_shape((h0, w0), &mut pilot[..])
                    .expect("frame-sized buffer");
                self.filter_stage(frame, stage(m, temporal), None, scratch, &mut [pv])?;
                self.filter_stage(
                    frame,
                    stage(MatchSource::Fresh, None),
                    Some(&pilot),
                    scratch,
                    std::slice::from_mut(out),
                )?;
            }
            Ok(())
        };
        let r = run();
        scratch.pilot = pilot;
        r
    }

    /// One stage of the filter path: the first (`pilot` None: threshold) or the Wiener stage
    /// (block matching on `pilot`, the frame-shaped first-stage estimate, whose coefficients
    /// set the weights).
    fn filter_stage(
        &self,
        frame: ArrayView2<'_, f32>,
        request: FilterRequest<'_>,
        pilot: Option<&[f32]>,
        scratch: &mut Scratch,
        outs: &mut [ArrayViewMut2<'_, f32>],
    ) -> Result<(), DenoiseError> {
        let sigma = request.noise.sigma();
        let (h0, w0) = frame.dim();
        let plan = self.plan_for(h0, w0)?;
        let grid = plan.grid;
        let (h, w) = (grid.h, grid.w);
        if let NoiseLevel::Map { variance, .. } = request.noise
            && variance.dim() != (h0, w0)
        {
            return Err(DenoiseError::Parameter {
                key: "noise".into(),
                reason: format!("variance map is {:?} for a {h0}x{w0} frame", variance.dim()),
            });
        }
        let count = plan.translations.len();
        if let MatchSource::Reuse(kept) = &request.matches
            && kept.len() < count
        {
            return Err(DenoiseError::Parameter {
                key: "loop_refresh".into(),
                reason: "no kept block matches to reuse".into(),
            });
        }
        scratch.reserve(ScratchNeeds::of(&plan, &request));
        let Scratch {
            padded,
            norms,
            variance,
            norm_scratch,
            sums,
            parts,
            translations,
            transforms,
            pilot_padded,
            ..
        } = scratch;
        pad_reflect_into(frame, h, w, padded);
        let pilot = match pilot {
            Some(p) => {
                let view = ArrayView2::from_shape((h0, w0), p).expect("frame-sized pilot");
                pad_reflect_into(view, h, w, pilot_padded);
                Some(&pilot_padded[..])
            }
            None => None,
        };
        // the block norms of the padded frame (of the pilot in the Wiener stage, which matches
        // on it), shared by the translations (rolled with it)
        if request.matches.matches_frame() {
            plan.matcher
                .norm_map_into(pilot.unwrap_or(padded), norm_scratch, norms);
        }
        let padded_variance = match request.noise {
            NoiseLevel::Uniform(_) => None,
            NoiseLevel::Map { variance: v, .. } => {
                pad_reflect_into(v, h, w, variance);
                Some(&variance[..])
            }
        };
        let alphas = request.alphas;
        for (num, wgt) in &mut sums[..alphas.len()] {
            for acc in [num, wgt] {
                acc.clear();
                acc.resize(h * w, 0.0);
            }
        }
        let inputs = FrameInputs {
            plan: &plan,
            padded,
            norms,
            variance: padded_variance,
            alphas,
            sigma,
            clip: request.clip,
            temporal: request.temporal,
            parallelism: request.parallelism,
            transforms,
            pilot,
        };
        let selected = request.translations.range(count);
        let mut source = request.matches;
        if let MatchSource::Keep(kept) = &mut source {
            kept.resize_with(count, Default::default);
        }
        let sums = &mut sums[..alphas.len()];
        // one translation (the loop mode's rotation) has nothing to run beside it: it runs as
        // on the calling thread, its own work (spins, aggregation) still on the pool
        let one_by_one = request.parallelism == Parallelism::Calling || selected.len() == 1;
        if one_by_one {
            // one set of buffers, the translations one after the other, summed as they end
            let pool = translations.get_mut().unwrap_or_else(|e| e.into_inner());
            if pool.is_empty() {
                pool.push(TranslationScratch::default());
            }
            let slot = &mut pool[0];
            for ti in selected {
                let tp = &plan.translations[ti];
                let m = match &mut source {
                    MatchSource::Fresh => MatchSlot::Fresh,
                    MatchSource::Keep(kept) => MatchSlot::Keep(&mut kept[ti]),
                    MatchSource::Reuse(kept) => MatchSlot::Reuse(&kept[ti]),
                };
                self.translation(&inputs, tp, m, slot)?;
                for (bufs, (num, wgt)) in slot.agg.iter().zip(sums.iter_mut()) {
                    for (img, acc) in [(&bufs.tiles.num, num), (&bufs.tiles.wgt, wgt)] {
                        roll_back_add(img, tp.shift, (h, w), acc);
                    }
                }
            }
        } else {
            use rayon::prelude::*;
            let jobs: Vec<(&TranslationPlan, MatchSlot<'_>)> = match &mut source {
                MatchSource::Fresh => plan.translations[selected.clone()]
                    .iter()
                    .map(|tp| (tp, MatchSlot::Fresh))
                    .collect(),
                MatchSource::Keep(kept) => plan.translations[selected.clone()]
                    .iter()
                    .zip(kept[selected.clone()].iter_mut())
                    .map(|(tp, m)| (tp, MatchSlot::Keep(m)))
                    .collect(),
                MatchSource::Reuse(kept) => plan.translations[selected.clone()]
                    .iter()
                    .zip(&kept[selected.clone()])
                    .map(|(tp, m)| (tp, MatchSlot::Reuse(m)))
                    .collect(),
            };
            let parts = &mut parts[..selected.len()];
            let pool = &*translations;
            jobs.into_par_iter()
                .zip(parts.par_iter_mut())
                .map(|((tp, m), part)| {
                    // the buffers of a translation that ended (warm), or new ones
                    let mut slot = take(pool);
                    let r = self.translation(&inputs, tp, m, &mut slot);
                    if r.is_ok() {
                        for (bufs, (num, wgt)) in slot.agg.iter().zip(part.iter_mut()) {
                            roll_back(&bufs.tiles.num, tp.shift, (h, w), num);
                            roll_back(&bufs.tiles.wgt, tp.shift, (h, w), wgt);
                        }
                    }
                    give(pool, slot);
                    r
                })
                .collect::<Result<Vec<()>, _>>()?;
            // summed in translation order, as on the calling thread
            for part in parts.iter() {
                for ((num, wgt), (pn, pw)) in sums.iter_mut().zip(part) {
                    for (acc, img) in [(num, pn), (wgt, pw)] {
                        for (a, v) in acc.iter_mut().zip(img) {
                            *a += v;
                        }
                    }
                }
            }
        }
        // the frame is the padded frame's top-left corner
        for (out, (num, wgt)) in outs.iter_mut().zip(sums.iter()) {
            for ((mut row, num), wgt) in out
                .rows_mut()
                .into_iter()
                .zip(num.chunks_exact(w))
                .zip(wgt.chunks_exact(w))
            {
                for ((o, n), d) in row.iter_mut().zip(num).zip(wgt) {
                    *o = n / d;
                }
            }
        }
        Ok(())
    }

    /// The filter path of a `kl:` basis: the frame's Wiener estimate in the whole-frame KL
    /// basis at each α (the noise model's σ̂ or variance map sets the weights).
    fn filter_frame_kl(
        &self,
        kl: &FrameKl,
        frame: ArrayView2<'_, f32>,
        request: &FilterRequest<'_>,
        outs: &mut [ArrayViewMut2<'_, f32>],
    ) -> Result<(), DenoiseError> {
        let file = |e: tetrad_bases::BasisError| DenoiseError::Parameter {
            key: "basis".into(),
            reason: format!("{}: {e}", self.config.basis),
        };
        if frame.dim() != kl.dims() {
            let (r, c) = kl.dims();
            return Err(DenoiseError::Parameter {
                key: "basis".into(),
                reason: format!(
                    "{} is for {r}x{c} frames, the frame is {}x{}",
                    self.config.basis,
                    frame.nrows(),
                    frame.ncols()
                ),
            });
        }
        let pixels = frame.as_standard_layout();
        let pixels = pixels.as_slice().expect("standard layout");
        let variance = match &request.noise {
            NoiseLevel::Uniform(_) => None,
            NoiseLevel::Map { variance, .. } => Some(variance.as_standard_layout()),
        };
        let noise = match &variance {
            None => PixelNoise::Sigma(request.noise.sigma()),
            Some(v) => PixelNoise::Variance(v.as_slice().expect("standard layout")),
        };
        for (out, &a) in outs.iter_mut().zip(request.alphas) {
            match out.as_slice_mut() {
                // the caller's buffer: no allocation per frame
                Some(o) => {
                    kl.estimate(pixels, noise, a as f32, None, o)
                        .map_err(file)?;
                }
                None => {
                    let mut est = vec![0.0f32; pixels.len()];
                    kl.estimate(pixels, noise, a as f32, None, &mut est)
                        .map_err(file)?;
                    for (o, &e) in out.iter_mut().zip(&est) {
                        *o = e;
                    }
                }
            }
        }
        Ok(())
    }

    /// One translation: its numerator and weight images per α (translated coordinates) are
    /// left in `slot.agg`. With a variance map each coefficient is thresholded at α times its
    /// own σ (the variance volume assembled like the data, propagated exactly); `sigma` (then
    /// the RMS σ̂) only sets the aggregation ε.
    fn translation(
        &self,
        inputs: &FrameInputs<'_>,
        tp: &TranslationPlan,
        source: MatchSlot<'_>,
        slot: &mut TranslationScratch,
    ) -> Result<(), DenoiseError> {
        slot.reserve(inputs.alphas.len());
        let grid = inputs.plan.grid;
        let (h, w, n) = (grid.h, grid.w, grid.n);
        let t = tp.shift;
        let TranslationScratch {
            g,
            g_norms,
            g_var,
            matches: fresh,
            spatial,
            match_scratch,
            index,
            ext,
            var_ext,
            history_g,
            pilot_g,
            pilot_ext,
            spins,
            agg,
        } = slot;
        // g[y][x] = padded[(y + t) mod h][(x + t) mod w]
        roll2_into(inputs.padded, h, w, t, t, g);
        if let Some(p) = inputs.pilot {
            roll2_into(p, h, w, t, t, pilot_g);
        }
        // block matching reads the pilot in the Wiener stage
        let seen: &[f32] = if inputs.pilot.is_some() { pilot_g } else { g };
        let mut find = |out: &mut Matches| {
            roll2_into(inputs.norms, h, w, t, t, g_norms);
            match (inputs.temporal, &inputs.plan.temporal_matcher) {
                (Some(tm), Some(matcher)) => {
                    matcher.match_frame_into(seen, g_norms, match_scratch, spatial);
                    let l = tm.history.len();
                    let stride = h + n - 1;
                    expand_temporal(spatial, l, tm.positions, grid.k, stride, out);
                }
                _ => match inputs.parallelism {
                    Parallelism::Calling => {
                        inputs
                            .plan
                            .matcher
                            .match_frame_into(seen, g_norms, match_scratch, out)
                    }
                    Parallelism::Pool => {
                        *out = inputs.plan.matcher.match_frame_with_norms(seen, g_norms)
                    }
                },
            }
        };
        let matches: &Matches = match source {
            MatchSlot::Reuse(m) => m,
            MatchSlot::Fresh => {
                find(fresh);
                fresh
            }
            MatchSlot::Keep(m) => {
                find(m);
                m
            }
        };
        let fixed = tp.path.fixed();
        // spatio-temporal groups: the earlier frames, translated like this one, stacked below it
        match inputs.temporal {
            Some(tm) if fixed => {
                history_g.resize_with(tm.history.len(), Vec::new);
                for (src, dst) in tm.history.iter().zip(history_g.iter_mut()) {
                    roll2_into(src, h, w, t, t, dst);
                }
                extend_stack_for_blocks(g, history_g, h, w, n, ext);
            }
            // the extended frame, once for both spins
            _ if fixed => extend_for_blocks(g, h, w, n, ext),
            _ => index.fill(matches, n, h, w),
        }
        if let Some(v) = inputs.variance {
            roll2_into(v, h, w, t, t, g_var);
            if fixed {
                extend_for_blocks(g_var, h, w, n, var_ext);
            }
        }
        if inputs.pilot.is_some() && fixed {
            extend_for_blocks(pilot_g, h, w, n, pilot_ext);
        }
        let src = SpinInputs {
            tp,
            g,
            ext,
            g_var,
            var_ext,
            matches,
            index,
            pilot: inputs.pilot.map(|_| (&pilot_g[..], &pilot_ext[..])),
        };
        // cycle spinning: the second volume is the first circularly shifted by (1, 1, 1)
        let [s0, s1] = spins;
        if self.config.cycle_spin {
            match inputs.parallelism {
                // the spins one after the other on the calling thread (on two threads of a
                // pool, `rayon::join`, they took longer in the loop mode: 0.25 → 0.29 ms per
                // frame, 2 cores)
                Parallelism::Calling => {
                    self.spin(inputs, &src, 0, s0)?;
                    self.spin(inputs, &src, 1, s1)?;
                }
                Parallelism::Pool => {
                    let (a, b) = rayon::join(
                        || self.spin(inputs, &src, 0, s0),
                        || self.spin(inputs, &src, 1, s1),
                    );
                    a?;
                    b?;
                }
            }
        } else {
            self.spin(inputs, &src, 0, s0)?;
        }
        let wts = AggWeights {
            window: &self.window,
            eps: (self.config.tv_epsilon as f32 * inputs.sigma).max(1e-6),
        };
        // aggregation in bands of rows on the pool, for frames large enough to pay for it (the
        // same bits either way)
        let parallel = inputs.parallelism == Parallelism::Pool
            && h * w >= PARALLEL_AGGREGATION_PIXELS
            && rayon::current_num_threads() > 1;
        for (ai, bufs) in agg[..inputs.alphas.len()].iter_mut().enumerate() {
            // the un-shifted average of the two spins and the clip are applied per group, as
            // aggregation reads it
            let f = Filtered {
                est: &s0.coefs[ai],
                spun: self.config.cycle_spin.then(|| &s1.coefs[ai][..]),
                clip: inputs.clip,
            };
            match tp.path {
                VolumePath::DepthHaar8x16 => {
                    aggregate_8x16_haar(&f, (h, w), matches, &wts, &mut bufs.tiles, parallel)
                }
                VolumePath::Fixed8x16 => {
                    aggregate_fixed::<8, 16>(&f, (h, w), matches, &wts, bufs, parallel)
                }
                VolumePath::Generic => aggregate_generic(&f, grid, matches, index, &wts, bufs),
            }
        }
        Ok(())
    }

    /// One cycle spin (`spin` = 1: the volume shifted by (1, 1, 1)) of one translation: the
    /// volume assembled, transformed, then per α thresholded and inverted into `s.coefs`.
    fn spin(
        &self,
        inputs: &FrameInputs<'_>,
        src: &SpinInputs<'_>,
        spin: usize,
        s: &mut SpinScratch,
    ) -> Result<(), DenoiseError> {
        let grid = inputs.plan.grid;
        let (h, w) = (grid.h, grid.w);
        let transform: &dyn VolumeTransform = src.tp.transform.as_ref();
        let len = transform.shape().len();
        let m = src.matches;
        let path = src.tp.path;
        let SpinScratch {
            coefs,
            pilot,
            var_volume,
            sd,
            index,
        } = s;
        let coefs = &mut coefs[..inputs.alphas.len()];
        let Some((v, copies)) = coefs.split_last_mut() else {
            return Ok(());
        };
        v.resize(len, 0.0);
        match path {
            VolumePath::DepthHaar8x16 => assemble_8x16_haar_from_ext(src.ext, h, w, m, v, spin),
            VolumePath::Fixed8x16 => assemble_fixed_from_ext::<8, 16>(src.ext, h, w, m, v, spin),
            VolumePath::Generic => assemble_generic(src.g, grid, m, src.index, v, spin, index),
        }
        // per-coefficient σ: the variance volume with the same matches and shift
        let sd = match inputs.variance {
            None => None,
            Some(_) => {
                var_volume.resize(len, 0.0);
                if path.fixed() {
                    assemble_fixed_from_ext::<8, 16>(src.var_ext, h, w, m, var_volume, spin);
                } else {
                    assemble_generic(src.g_var, grid, m, src.index, var_volume, spin, index);
                }
                sd.resize(len, 0.0);
                transform.coefficient_variance(var_volume, sd)?;
                for c in sd.iter_mut() {
                    *c = c.max(0.0).sqrt();
                }
                Some(&sd[..])
            }
        };
        // a scratch of the transform's own length: no re-zeroing per call; from the pool, so
        // that spins run one after the other share it
        let mut scratch = take(inputs.transforms);
        let tscratch = &mut scratch;
        tscratch.resize(transform.scratch_len(), 0.0);
        let pre_haar = path == VolumePath::DepthHaar8x16;
        if pre_haar {
            transform.forward_after_depth_haar_unchecked(v, tscratch);
        } else {
            transform.forward_unchecked(v, tscratch);
        }
        // the Wiener stage: the pilot's volume at the same matches and shift, transformed
        let pilot = match src.pilot {
            None => None,
            Some((pg, pext)) => {
                pilot.resize(len, 0.0);
                match path {
                    VolumePath::DepthHaar8x16 => {
                        assemble_8x16_haar_from_ext(pext, h, w, m, pilot, spin)
                    }
                    VolumePath::Fixed8x16 => {
                        assemble_fixed_from_ext::<8, 16>(pext, h, w, m, pilot, spin)
                    }
                    VolumePath::Generic => {
                        assemble_generic(pg, grid, m, src.index, pilot, spin, index)
                    }
                }
                if pre_haar {
                    transform.forward_after_depth_haar_unchecked(pilot, tscratch);
                } else {
                    transform.forward_unchecked(pilot, tscratch);
                }
                Some(&pilot[..])
            }
        };
        // every α but the last thresholds a copy of the coefficients, the last one them
        for c in copies.iter_mut() {
            c.resize(len, 0.0);
            c.copy_from_slice(v);
        }
        for (c, &a) in copies.iter_mut().chain([v]).zip(inputs.alphas) {
            let noise = match sd {
                None => CoefficientNoise::Uniform(inputs.sigma),
                Some(sd) => CoefficientNoise::PerCoefficient(sd),
            };
            match pilot {
                Some(p) => transform.wiener_with(c, p, noise),
                None => transform.shrink_with(c, noise, a as f32, self.config.shrinkage),
            }
            if pre_haar {
                // the last depth step is undone by the aggregation as it reads
                transform.inverse_before_depth_haar_unchecked(c, tscratch);
            } else {
                transform.inverse_unchecked(c, tscratch);
            }
        }
        give(inputs.transforms, scratch);
        Ok(())
    }
}

/// The padded frame size (pixels) from which aggregation runs in parallel on the pool.
const PARALLEL_AGGREGATION_PIXELS: usize = 96 * 96;

/// A numerator or weight image of translation `t` rolled back to padded coordinates
/// (padded[(y + t)][(x + t)] ← translated [y][x]), into `out`.
fn roll_back(img: &[f32], t: usize, (h, w): (usize, usize), out: &mut Vec<f32>) {
    roll2_into(img, h, w, h - t % h, w - t % w, out);
}

/// [`roll_back`] added into `acc` (`h × w`) as it is read: `acc += rolled back img`, the same
/// sums without the rolled copy.
fn roll_back_add(img: &[f32], t: usize, (h, w): (usize, usize), acc: &mut [f32]) {
    let (dy, dx) = (h - t % h, (w - t % w) % w);
    for (y, dst) in acc.chunks_exact_mut(w).enumerate() {
        let src = &img[((y + dy) % h) * w..][..w];
        let (head, tail) = dst.split_at_mut(w - dx);
        for (a, v) in head.iter_mut().zip(&src[dx..]) {
            *a += v;
        }
        for (a, v) in tail.iter_mut().zip(&src[..dx]) {
            *a += v;
        }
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
