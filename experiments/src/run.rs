//! One place that assembles a closed-loop run from its spec: the loop configuration (seeds,
//! controller, modes, normalisation), the frame processor (None: the noisy frames; the
//! denoiser, per frame or in its loop mode, with the loop's bad pixels as its map) and the
//! recordings. The CLI's `simulate` and `quickstart`, the sweeps, the tuning and the studies
//! all run their loops through [`run_loop`].
//!
//! **Calibration cache.** Every loop of the process calibrates through [`system`], which uses
//! the cache set by [`set_calibration_cache`] (none by default; `tetrad sweep` and the figure
//! experiments set `RUNS/calibration`, the CLI's `--calibration-cache DIR` any folder): the
//! runs of a sweep that share a calibration key (see [`tetrad_sim::calibration_cache`])
//! calibrate once, across its shards too, with the same bits as a fresh calibration.

use anyhow::{Context, Result};
use tetrad_denoise::{DenoiseConfig, Denoiser};
use tetrad_sim::{CalibrationCache, Observer, SimError, System};
use tetrad_sim::{FrameProcessor, NoProcessing, Recordings, RunOptions, RunResult, ScaoConfig};

use crate::loop_run::{DenoiseProcessor, LoopModeProcessor};

static CALIBRATION_CACHE: std::sync::RwLock<Option<CalibrationCache>> =
    std::sync::RwLock::new(None);

/// Use the calibration cache in `dir` (None: none) for every loop this process calibrates from
/// now on, keyed also by this build's version and commit.
pub fn set_calibration_cache(dir: Option<&std::path::Path>) {
    let cache = dir.map(|d| CalibrationCache::new(d, crate::provenance::LONG_VERSION));
    *CALIBRATION_CACHE
        .write()
        .unwrap_or_else(std::sync::PoisonError::into_inner) = cache;
}

/// The calibration cache in use ([`set_calibration_cache`]).
pub fn calibration_cache() -> Option<CalibrationCache> {
    CALIBRATION_CACHE
        .read()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
        .clone()
}

/// Build and calibrate the system of `config` through the calibration cache in use.
pub fn system(config: &ScaoConfig) -> Result<System, SimError> {
    System::new_cached(config.clone(), calibration_cache().as_ref())
}

/// The frame processor of a loop: the noisy frames (None), or the denoiser with the loop's bad
/// pixels (hot, dead) as its bad-pixel map — per frame, or its loop mode when the filter
/// config has a loop key.
pub fn loop_processor(
    sys: &System,
    denoise: Option<&DenoiseConfig>,
) -> Result<Box<dyn FrameProcessor>> {
    Ok(match denoise {
        Some(d) => {
            let mut den = Denoiser::new(d.clone())?;
            let bad = sys.bad_pixel_map();
            if bad.iter().any(|&b| b) {
                den = den.with_bad_pixels(bad);
            }
            match d.loop_config() {
                Some(_) => Box::new(LoopModeProcessor::new(
                    tetrad_denoise::LoopDenoiser::from_denoiser(den)?,
                )),
                None => Box::new(DenoiseProcessor::from_denoiser(den)),
            }
        }
        None => Box::new(NoProcessing),
    })
}

/// What [`run_loop`] gives.
pub struct LoopOutput {
    /// The run's result.
    pub result: RunResult,
    /// The recordings `options` asked for.
    pub recordings: Recordings,
    /// Calibration time (s) and, of it, the interaction matrix (s).
    pub calibration_s: (f64, f64),
    /// The calibrated system (modal basis, interaction matrix, geometry).
    pub system: System,
}

/// Calibrate the loop of `config`, build its frame processor from `denoise` and its
/// controller from `control.controller`, and run it with the recordings of `options` and the
/// caller's `observers` (a progress bar, a diagnostic). Errors name `label`.
pub fn run_loop(
    config: &ScaoConfig,
    denoise: Option<&DenoiseConfig>,
    options: &RunOptions,
    label: &str,
    observers: &mut [&mut dyn Observer],
) -> Result<LoopOutput> {
    run_loop_with_processor(
        config,
        |sys| loop_processor(sys, denoise),
        options,
        label,
        observers,
    )
}

/// [`run_loop`] with the frame processor that `processor` makes for the calibrated system
/// (e.g. one of the caller's own, such as a Python callable).
pub fn run_loop_with_processor<'p>(
    config: &ScaoConfig,
    processor: impl FnOnce(&System) -> Result<Box<dyn FrameProcessor + 'p>>,
    options: &RunOptions,
    label: &str,
    observers: &mut [&mut dyn Observer],
) -> Result<LoopOutput> {
    let system =
        system(config).with_context(|| format!("{label}: building and calibrating the loop"))?;
    let mut processor =
        processor(&system).with_context(|| format!("{label}: building the denoiser"))?;
    let mut controller = system
        .config
        .control
        .controller
        .build(system.config.control.gain)
        .with_context(|| format!("{label}: building the controller"))?;
    let (result, recordings) = system
        .run_recorded(processor.as_mut(), controller.as_mut(), options, observers)
        .with_context(|| format!("{label}: loop"))?;
    Ok(LoopOutput {
        result,
        recordings,
        calibration_s: (system.calibration_s, system.interaction_matrix_s),
        system,
    })
}
