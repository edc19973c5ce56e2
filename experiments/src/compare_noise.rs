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
