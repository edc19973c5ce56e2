//! `tetrad experiment compare-noise`: the noise models of the filter side by side.
//!
//! Each model denoises the same frame sequences, one frame after the other (the `previous`
//! and `mean` pilots need the order), with the same filter (α, basis, …) otherwise:
//!
//! | label | noise | pilot |
//! |---|---|---|
//! | `global` | the paper's global σ̂ (multilayer estimator) | — |
//! | `map` | photon + read variance map | frame smoothed by 1.5 px |
//! | `map-prev` | same | previous denoised frame (first frame: smoothed) |
//! | `map-mean` | same | running mean of the raw frames so far |
//! | `gat` | generalised Anscombe + exact unbiased inverse | — |
//! | `fit` | blind per-frame fit `a·ŝ + b` | smoothed frame |
//!
//! Cases: the OOPAO frames (mag 14, 16; detector known from the reference README: g = F = 1,
//! RON 1 e- rounded to whole electrons, variance 1.083 e-²) and frames of our own loop
//! (`vlt-paper`, mag 14, noisy loop, frames and their noiseless expectation recorded) at RON
//! 0.1, 1 and 3 e- and an EMCCD (G = 100, 10 e- output read noise, F = 2 on the filter side).
//! Scores as [`crate::reference`]: modal error ratio and modal gain on the controlled KL modes
//! (the loop's own interaction matrix for loop frames), flux bias = mean over frames of the
//! denoised minus noiseless flux summed over the valid pixels, and wall ms per frame.

use std::time::Instant;

use ndarray::{Array2, ArrayView2};
use serde::Serialize;
use tetrad_denoise::{DenoiseConfig, Denoiser, NoiseKind, PilotKind};
use tetrad_noise::{DetectorNoise, rounded_normal_variance};
use tetrad_sim::SlopeGeometry;

use crate::reference::{MagnitudeSet, ModalProjector, ModalTally, OopaoReference, ReferenceError};

/// Errors of the comparison.
#[derive(Debug, thiserror::Error)]
pub enum CompareError {
    /// A model failed (frame index when a frame did).
    #[error("model {model}{}: {source}", frame.map(|i| format!(", frame {i}")).unwrap_or_default())]
    Model {
        /// Model label.
        model: String,
        /// Frame index.
        frame: Option<usize>,
        /// Cause.
        source: tetrad_denoise::DenoiseError,
    },
    /// Scoring failed.
    #[error(transparent)]
    Reference(#[from] ReferenceError),
    /// The loop failed.
    #[error(transparent)]
    Sim(#[from] tetrad_sim::SimError),
}

fn model_err(model: &str) -> impl Fn((usize, tetrad_denoise::DenoiseError)) -> CompareError + '_ {
    move |(i, e)| CompareError::Model {
        model: model.into(),
        frame: Some(i),
        source: e,
    }
}

fn build(model: &str, config: &DenoiseConfig) -> Result<Denoiser, CompareError> {
    Denoiser::new(config.clone()).map_err(|e| CompareError::Model {
        model: model.into(),
        frame: None,
        source: e,
    })
}

/// (noisy frames, noiseless frames, interaction matrix `[slopes, modes]`, slope geometry).
pub type LoopFrames = (
    Vec<Array2<f32>>,
    Vec<Array2<f32>>,
    Array2<f64>,
    SlopeGeometry,
);

/// A denoised sequence (frame, σ̂ per frame), or the index of the failing frame and why.
pub type SequenceResult = Result<Vec<(Array2<f32>, f32)>, (usize, tetrad_denoise::DenoiseError)>;

/// Frames of our own loop: the noisy loop (no processor) with frames and their noiseless
/// expectation recorded after `discard`; returns (noisy, noiseless, interaction matrix
/// `[slopes, modes]`, slope geometry).
pub fn loop_frames(
    cfg: &tetrad_sim::ScaoConfig,
    progress: impl FnMut(usize),
) -> Result<LoopFrames, CompareError> {
    let lf = crate::learned::record_frames(cfg, 1, progress).map_err(|e| match e {
        crate::learned::RecordError::Sim(e) => CompareError::Sim(e),
        crate::learned::RecordError::Shape(e) => ReferenceError::Data(e.to_string()).into(),
    })?;
    let split = |v: &ndarray::Array3<f32>| -> Vec<Array2<f32>> {
        v.outer_iter().map(|f| f.to_owned()).collect()
    };
    Ok((split(&lf.noisy), split(&lf.noiseless), lf.im, lf.geometry))
}

/// One model of the comparison.
#[derive(Clone, Debug, Serialize)]
pub struct ModelSpec {
    /// Label in the table.
    pub label: String,
    /// Filter configuration.
    pub config: DenoiseConfig,
}

/// The models compared, for a detector.
pub fn models(base: &DenoiseConfig, detector: DetectorNoise) -> Vec<ModelSpec> {
    let with = |label: &str, noise: NoiseKind, pilot: PilotKind| ModelSpec {
        label: label.into(),
        config: DenoiseConfig {
            noise,
            pilot,
            detector,
            ..base.clone()
        },
    };
    vec![
        with("global", NoiseKind::Global, PilotKind::Smooth),
        with("map", NoiseKind::Map, PilotKind::Smooth),
        with("map-prev", NoiseKind::Map, PilotKind::Previous),
        with("map-mean", NoiseKind::Map, PilotKind::Mean),
        with("gat", NoiseKind::Gat, PilotKind::Smooth),
        with("fit", NoiseKind::Fit, PilotKind::Smooth),
    ]
}

/// The detector of the OOPAO reference frames (g = F = 1, rounded 1 e- read noise).
pub fn oopao_detector() -> DetectorNoise {
    DetectorNoise {
        ron: rounded_normal_variance(1.0).sqrt(),
        ..DetectorNoise::default()
    }
}

/// Denoise a sequence in order, feeding the configured pilot (`previous`: the last denoised
/// frame; `mean`: the running mean of the raw frames including the current one; `smooth`:
/// none). Returns the denoised frames and the σ̂ of each.
pub fn denoise_sequence(denoiser: &Denoiser, frames: &[ArrayView2<'_, f32>]) -> SequenceResult {
    let pilot_kind = denoiser.config().pilot;
    let mut out: Vec<(Array2<f32>, f32)> = Vec::with_capacity(frames.len());
    let mut sum: Option<Array2<f64>> = None;
    for (i, f) in frames.iter().enumerate() {
        let mean;
        let pilot = match pilot_kind {
            PilotKind::Smooth => None,
            PilotKind::Previous => out.last().map(|(p, _)| p.view()),
            PilotKind::Mean => {
                let s = sum.get_or_insert_with(|| Array2::zeros(f.dim()));
                s.zip_mut_with(f, |a, &b| *a += f64::from(b));
                let n = (i + 1) as f64;
                mean = s.mapv(|v| (v / n) as f32);
                Some(mean.view())
            }
        };
        let d = denoiser
            .denoise_with_pilot(f.view(), pilot)
            .map_err(|e| (i, e))?;
        out.push((d.frame, d.sigma));
    }
    Ok(out)
}

/// What a case is scored against.
pub struct Truth<'a> {
    /// Modal projector (controlled modes).
    pub projector: &'a ModalProjector,
    /// Slope geometry.
    pub geometry: &'a SlopeGeometry,
    /// Noiseless modal coefficients per frame.
    pub modal: Vec<Vec<f64>>,
    /// Noiseless valid flux per frame.
    pub flux: Vec<f64>,
}

impl<'a> Truth<'a> {
    /// The first `frames` frames of an OOPAO magnitude set, projected with `projector`.
    pub fn of_oopao(
        projector: &'a ModalProjector,
        reference: &'a OopaoReference,
        set: &MagnitudeSet,
        frames: usize,
    ) -> Self {
        Truth {
            projector,
            geometry: &reference.geometry,
            modal: (0..frames)
                .map(|i| projector.project(&set.noiseless_slopes.row(i).to_vec()))
                .collect(),
            flux: set.noiseless_valid_flux[..frames].to_vec(),
        }
    }
}

/// Scores of one model on one case.
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct Row {
    /// Case label.
    pub case: String,
    /// Model label.
    pub model: String,
    /// Modal error ratio (denoised vs noisy).
    pub modal_error_ratio: f64,
    /// Modal gain of the denoised slopes.
    pub modal_gain: f64,
    /// Mean denoised − noiseless valid flux (e-).
    pub flux_bias: f64,
    /// Mean noiseless valid flux (e-).
    pub noiseless_flux: f64,
    /// Mean σ̂ (e-; RMS σ̂ for per-pixel models, 1 for gat).
    pub sigma_mean: f64,
    /// Wall ms per frame (sequential over frames, translations in parallel).
    pub ms_per_frame: f64,
    /// Frames.
    pub frames: usize,
}

/// Score denoised frames against the truth.
pub fn score(
    truth: &Truth<'_>,
    noisy: &[ArrayView2<'_, f32>],
    denoised: &[ArrayView2<'_, f32>],
) -> Result<(f64, f64, f64), ReferenceError> {
    let mut tally = ModalTally::default();
    for (i, (n, d)) in noisy.iter().zip(denoised).enumerate() {
        let m0 = &truth.modal[i];
        let mn = truth.projector.project(&truth.geometry.slopes(n.view())?);
        let md = truth.projector.project(&truth.geometry.slopes(d.view())?);
        tally.add(
            m0,
            &mn,
            &md,
            truth.geometry.valid_flux(d.view()) - truth.flux[i],
        );
    }
    Ok((tally.error_ratio(), tally.gain(), tally.flux_change_mean()))
}

/// Run every model on one case.
pub fn run_case(
    case: &str,
    truth: &Truth<'_>,
    noisy: &[ArrayView2<'_, f32>],
    specs: &[ModelSpec],
    mut tick: impl FnMut(),
) -> Result<Vec<Row>, CompareError> {
    let mut rows = Vec::new();
    for spec in specs {
        let den = build(&spec.label, &spec.config)?;
        let t0 = Instant::now();
        let out = denoise_sequence(&den, noisy).map_err(model_err(&spec.label))?;
        let ms = t0.elapsed().as_secs_f64() * 1e3 / noisy.len().max(1) as f64;
        let views: Vec<ArrayView2<'_, f32>> = out.iter().map(|(f, _)| f.view()).collect();
        let (ratio, gain, flux) = score(truth, noisy, &views)?;
        rows.push(Row {
            case: case.into(),
            model: spec.label.clone(),
            modal_error_ratio: ratio,
            modal_gain: gain,
            flux_bias: flux,
            noiseless_flux: truth.flux.iter().sum::<f64>() / truth.flux.len().max(1) as f64,
            sigma_mean: out.iter().map(|(_, s)| f64::from(*s)).sum::<f64>()
                / out.len().max(1) as f64,
            ms_per_frame: ms,
            frames: noisy.len(),
        });
        tick();
    }
    Ok(rows)
}

/// Hot-pixel check: `hot` bright pixels (value `level` e- added) at fixed valid pixels of every
/// frame; returns (modal error ratio of the clean frames denoised, of the hot frames denoised
/// with the bad-pixel map, of the hot frames without the map, all outputs finite), the ratios
/// against the clean noisy frames' error.
pub fn hot_pixel_check(
    truth: &Truth<'_>,
    noisy: &[ArrayView2<'_, f32>],
    config: &DenoiseConfig,
    positions: &[(usize, usize)],
    level: f32,
) -> Result<(f64, f64, f64, bool), CompareError> {
    let (h, w) = noisy.first().map(|f| f.dim()).unwrap_or((0, 0));
    let mut bad = Array2::from_elem((h, w), false);
    for &(r, c) in positions {
        bad[[r, c]] = true;
    }
    let hot: Vec<Array2<f32>> = noisy
        .iter()
        .map(|f| {
            let mut g = f.to_owned();
            for &(r, c) in positions {
                g[[r, c]] += level;
            }
            g
        })
        .collect();
    let hot_views: Vec<ArrayView2<'_, f32>> = hot.iter().map(|f| f.view()).collect();
    let plain = build("hot-pixel check", config)?;
    let masked = build("hot-pixel check", config)?.with_bad_pixels(bad);
    let run =
        |d: &Denoiser, frames: &[ArrayView2<'_, f32>]| -> Result<Vec<Array2<f32>>, CompareError> {
            Ok(denoise_sequence(d, frames)
                .map_err(model_err("hot-pixel check"))?
                .into_iter()
                .map(|(f, _)| f)
                .collect())
        };
    let clean = run(&plain, noisy)?;
    let with_map = run(&masked, &hot_views)?;
    let without = run(&plain, &hot_views)?;
    let finite = with_map.iter().all(|f| f.iter().all(|v| v.is_finite()));
    fn v(x: &[Array2<f32>]) -> Vec<ArrayView2<'_, f32>> {
        x.iter().map(|f| f.view()).collect()
    }
    let r_clean = score(truth, noisy, &v(&clean))?.0;
    let r_map = score(truth, noisy, &v(&with_map))?.0;
    let r_without = score(truth, noisy, &v(&without))?.0;
    Ok((r_clean, r_map, r_without, finite))
}

/// The Markdown table of the rows.
pub fn markdown(rows: &[Row]) -> String {
    let mut s = String::from(
        "| case | model | modal error ratio | modal gain | flux bias (e-) | flux bias (% of flux) | mean σ̂ | ms/frame |\n|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        s.push_str(&format!(
            "| {} | {} | {:.3} | {:.3} | {:+.1} | {:+.2} | {:.3} | {:.2} |\n",
            r.case,
            r.model,
            r.modal_error_ratio,
            r.modal_gain,
            r.flux_bias,
            100.0 * r.flux_bias / r.noiseless_flux,
            r.sigma_mean,
            r.ms_per_frame
        ));
    }
    s
}

/// The whole comparison (`tetrad experiment compare-noise`): every model of [`models`] on the
/// OOPAO frames (mag 14 and 16, the first `frames` of each) and on four loop cases
/// (`vlt-paper` mag 14, RON 0.1, 1 and 3 e-, an EMCCD; `iterations` steps, the first 50
/// discarded), at one α; and the hot-pixel check on OOPAO mag 14.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CompareNoise {
    /// Loop steps per loop case (> 50: the first 50 are discarded).
    pub iterations: usize,
    /// OOPAO frames per magnitude (1..=200).
    pub frames: usize,
    /// Threshold factor α of every model.
    pub alpha: f64,
}

impl Default for CompareNoise {
    fn default() -> Self {
        CompareNoise {
            iterations: 150,
            frames: 200,
            alpha: 1.75,
        }
    }
}

/// The hot-pixel check: modal error ratio on clean frames, on hot frames with the bad-pixel
/// map, on hot frames without it, and whether the output stayed finite.
pub type HotPixels = (f64, f64, f64, bool);

/// The result of [`CompareNoise::run`].
#[derive(Clone, Debug)]
pub struct NoiseReport {
    /// The study's parameters.
    pub study: CompareNoise,
    /// The filter every model shares (α set).
    pub config: DenoiseConfig,
    /// Models per case.
    pub models: usize,
    /// One row per case and model, in order.
    pub rows: Vec<Row>,
    /// The hot-pixel check.
    pub hot: Option<HotPixels>,
}

impl CompareNoise {
    /// Run the comparison on the current thread pool; each case's rows are kept in `runs`
    /// ([`tetrad_lab::cached`]) when given.
    pub fn run(
        &self,
        runs: Option<&std::path::Path>,
        progress: &dyn crate::progress::Progress,
    ) -> anyhow::Result<NoiseReport> {
        use crate::cache::cached;
        use ndarray::Axis;
        let CompareNoise {
            iterations,
            frames: n_frames,
            alpha,
        } = *self;
        if iterations <= 50 {
            anyhow::bail!("--iterations must be > 50 (the first 50 steps are discarded)");
        }
        if n_frames == 0 || n_frames > 200 {
            anyhow::bail!("--frames must be in 1..=200");
        }
        let base = DenoiseConfig {
            alpha,
            ..DenoiseConfig::default()
        };
        base.validate()?;
        let n_models = models(&base, oopao_detector()).len();
        // loop cases: (label, RON, EM gain, filter-side detector)
        let loop_cases: Vec<(String, f64, f64)> = vec![
            ("loop RON 0.1".into(), 0.1, 1.0),
            ("loop RON 1".into(), 1.0, 1.0),
            ("loop RON 3".into(), 3.0, 1.0),
            ("loop EMCCD G=100 RON 10".into(), 10.0, 100.0),
        ];
        let total = ((2 + loop_cases.len()) * n_models) as u64;
        progress.stage("model runs", total);
        let mut rows = Vec::new();
        let reference = OopaoReference::load(&crate::reference::default_data_dir())?;
        let mut hot = None;
        for mag in [14u32, 16] {
            progress.message(&format!("OOPAO mag {mag}"));
            let set = reference.magnitude(mag)?;
            let proj = ModalProjector::new(reference.im.view(), set.n_modes)?;
            let nf = n_frames.min(set.noisy.dim().0);
            let truth = Truth::of_oopao(&proj, &reference, &set, nf);
            let views: Vec<_> = set.noisy.axis_iter(Axis(0)).take(nf).collect();
            let specs = models(&base, oopao_detector());
            let key = serde_json::json!({"case": format!("OOPAO mag {mag}"), "frames": nf, "models": &specs});
            rows.extend(cached(runs, "compare-noise", &key, || {
                Ok(run_case(
                    &format!("OOPAO mag {mag}"),
                    &truth,
                    &views,
                    &specs,
                    || progress.inc(),
                )?)
            })?);
            progress.set_position(rows.len() as u64);
            if mag == 14 {
                // 5 hot pixels (+300 e-) inside the valid pupils, the map model, up to 50 frames
                let positions = [(8, 8), (12, 35), (30, 30), (36, 10), (15, 14)];
                let cfg = specs[1].config.clone();
                let k = nf.min(50);
                hot = Some(hot_pixel_check(
                    &Truth {
                        modal: truth.modal[..k].to_vec(),
                        flux: truth.flux[..k].to_vec(),
                        ..truth
                    },
                    &views[..k],
                    &cfg,
                    &positions,
                    300.0,
                )?);
            }
        }
        let base_loop = crate::loop_run::load_config("vlt-paper", None)?;
        for (label, ron, em) in &loop_cases {
            progress.message(&format!("{label}: loop"));
            let mut cfg = base_loop.clone();
            cfg.run.magnitude = 14.0;
            cfg.run.iterations = iterations;
            cfg.run.discard = 50;
            cfg.detector.ron = *ron;
            cfg.detector.em_gain = *em;
            // the filter side knows the detector: rounded read noise, EM excess factor
            let det = tetrad_noise::DetectorNoise {
                ron: tetrad_noise::rounded_normal_variance(*ron).sqrt() / em,
                excess_factor: if *em > 1.0 { 2.0 } else { 1.0 },
                ..tetrad_noise::DetectorNoise::default()
            };
            let specs = models(&base, det);
            let key = serde_json::json!({"case": label, "loop": &cfg, "models": &specs});
            rows.extend(cached(runs, "compare-noise", &key, || {
                let (noisy, noiseless, im, geometry) = loop_frames(&cfg, |_| {})?;
                let proj = ModalProjector::new(im.view(), im.ncols())?;
                let truth = Truth {
                    projector: &proj,
                    geometry: &geometry,
                    modal: noiseless
                        .iter()
                        .map(|f| geometry.slopes(f.view()).map(|s| proj.project(&s)))
                        .collect::<Result<_, _>>()?,
                    flux: noiseless
                        .iter()
                        .map(|f| geometry.valid_flux(f.view()))
                        .collect(),
                };
                progress.message(label);
                let views: Vec<_> = noisy.iter().map(|f| f.view()).collect();
                Ok(run_case(label, &truth, &views, &specs, || progress.inc())?)
            })?);
            progress.set_position(rows.len() as u64);
        }
        progress.finish();
        Ok(NoiseReport {
            study: *self,
            config: base,
            models: n_models,
            rows,
            hot,
        })
    }
}

impl NoiseReport {
    /// The table (every model on every case) and the hot-pixel line.
    pub fn markdown(&self) -> String {
        let CompareNoise {
            iterations,
            frames: n_frames,
            alpha,
        } = self.study;
        let (base, rows, hot) = (&self.config, &self.rows, self.hot);
        let mut md = format!(
            "# compare-noise\n\nα = {alpha}, basis {}, {} OOPAO frames per magnitude, loop: vlt-paper mag 14, {} frames per case (steps 50..{iterations}), frames denoised in order.\n\n",
            base.basis,
            n_frames,
            iterations - 50
        );
        md.push_str(&markdown(rows));
        if let Some((clean, with_map, without, finite)) = hot {
            md.push_str(&format!(
                "\nHot pixels (OOPAO mag 14, {} frames, 5 pixels +300 e-, map model): modal error ratio clean {clean:.3}, hot with the bad-pixel map {with_map:.3} ({:+.1} %), hot without the map {without:.3}; output finite: {finite}\n",
                n_frames.min(50),
                100.0 * (with_map / clean - 1.0)
            ));
        }
        md
    }

    /// Write `compare_noise.md`, `.json` and `.png` (modal error ratio per case, one line per
    /// model) into `out`, atomically.
    pub fn write(&self, out: &std::path::Path) -> anyhow::Result<()> {
        use crate::npy::write_bytes_atomic;
        let (iterations, n_frames, n_models) =
            (self.study.iterations, self.study.frames, self.models);
        let (base, rows, hot) = (&self.config, &self.rows, self.hot);
        let md = self.markdown();
        write_bytes_atomic(&out.join("compare_noise.md"), md.as_bytes())?;
        let doc = serde_json::json!({"rows": rows, "hot_pixels": hot.map(|h| serde_json::json!({"clean": h.0, "with_map": h.1, "without_map": h.2, "finite": h.3})), "config": base, "iterations": iterations, "oopao_frames": n_frames});
        write_bytes_atomic(
            &out.join("compare_noise.json"),
            serde_json::to_string_pretty(&crate::provenance::stamp(doc))?.as_bytes(),
        )?;
        // PNG: modal error ratio per case (x = case index), one line per model
        let cases: Vec<String> = rows.iter().fold(Vec::new(), |mut v, r| {
            if !v.contains(&r.case) {
                v.push(r.case.clone());
            }
            v
        });
        let labels: Vec<String> = rows
            .iter()
            .take(n_models)
            .map(|r| r.model.clone())
            .collect();
        let series: Vec<(String, Vec<(f64, f64)>)> = labels
            .iter()
            .map(|m| {
                let pts = rows
                    .iter()
                    .filter(|r| &r.model == m)
                    .map(|r| {
                        (
                            cases.iter().position(|c| c == &r.case).unwrap_or(0) as f64,
                            r.modal_error_ratio,
                        )
                    })
                    .collect();
                (m.clone(), pts)
            })
            .collect();
        let series_ref: Vec<(&str, Vec<(f64, f64)>)> = series
            .iter()
            .map(|(m, p)| (m.as_str(), p.clone()))
            .collect();
        let tmp = out.join(".compare_noise.tmp.png");
        crate::plot::lines(
            &tmp,
            &format!(
                "modal error ratio by noise model (cases 0..{}: {})",
                cases.len() - 1,
                cases.join(", ")
            ),
            "case",
            "modal error ratio",
            &series_ref,
        )
        .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
        std::fs::rename(&tmp, out.join("compare_noise.png"))?;
        Ok(())
    }
}
