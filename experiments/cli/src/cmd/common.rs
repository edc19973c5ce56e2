//! Helpers shared by several commands: the filter options, thread pools, progress bars, frame
//! checks, slope normalisations and loop runs.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use ndarray::{Array3, Axis};
use tetrad_denoise::{BasisSpec, DenoiseConfig, EstimatorKind};
use tetrad_sim::{Recordings, RunOptions, ScaoConfig};

/// The filter options of `denoise`, `bench denoise` and `evaluate`.
#[derive(Args, Clone, Debug)]
pub(crate) struct FilterOpts {
    /// Threshold factor α (threshold = α·σ̂·subband gain).
    #[arg(long)]
    alpha: Option<f64>,
    /// Reference block size N.
    #[arg(long)]
    block: Option<usize>,
    /// Sparse basis: bior1.5, bior4.4, haar, dct, pca:FILE.npz (learned tile basis),
    /// dict:FILE.npz (learned dictionary), kl:FILE.npz (whole-frame KL basis: a Wiener estimate
    /// of the frame instead of the filter).
    #[arg(long)]
    basis: Option<String>,
    /// Noise estimator: paper, chen, mad.
    #[arg(long)]
    estimator: Option<String>,
    /// Fixed noise σ in e- (skips the estimator).
    #[arg(long)]
    sigma: Option<f64>,
    /// Noise model: global (one σ̂, default), map (photon + read variance map), gat
    /// (generalised Anscombe, exact unbiased inverse), fit (blind a·mean + b per frame).
    #[arg(long)]
    noise: Option<String>,
    /// Read noise RMS (e-) of the detector (map, gat); with --em-gain, at the output amplifier.
    #[arg(long)]
    ron: Option<f64>,
    /// EMCCD gain G > 1: excess factor F = 2 and read noise ron/G (map, gat).
    #[arg(long)]
    em_gain: Option<f64>,
    /// Mean dark current subtracted from the frames (e-/px/frame; map, gat).
    #[arg(long)]
    dark: Option<f64>,
    /// Mean sky background subtracted from the frames (e-/px/frame; map, gat).
    #[arg(long)]
    background: Option<f64>,
    /// Pilot of the map and fit models: smooth, previous (previous denoised frame of the
    /// stack), mean (running mean of the stack).
    #[arg(long)]
    pilot: Option<String>,
    /// Pupil transform: frame (the four pupils as one image, default) or hadamard (filter the
    /// cross-pupil Hadamard channels of the four frame quadrants).
    #[arg(long)]
    pupils: Option<String>,
    /// Bad-pixel map (.npy or FITS, [H, W], bool or numbers; non-zero = bad): those pixels are not
    /// trusted (replaced from their good neighbours before filtering).
    #[arg(long)]
    pub(crate) bad_pixels: Option<PathBuf>,
    /// α scheme: global (--alpha), table:FILE (by = "flux"|"magnitude", points = [[x, α], …]),
    /// per-mode:FILE (alphas = [...]; a loop scheme: `denoise` uses --alpha with it).
    #[arg(long)]
    alpha_scheme: Option<String>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Filter config (TOML); command-line options override it.
    #[arg(long)]
    config: Option<PathBuf>,
}

impl FilterOpts {
    /// The `--alpha` given, if any (for commands that score their own α values).
    pub(crate) fn alpha(&self) -> Option<f64> {
        self.alpha
    }

    /// The filter config: the `--config` file (or the defaults) with the options applied.
    pub(crate) fn config(&self) -> Result<DenoiseConfig> {
        let mut cfg = match &self.config {
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .with_context(|| format!("reading config {}", p.display()))?;
                DenoiseConfig::from_toml_str(&text)
                    .with_context(|| format!("config file {}", p.display()))?
            }
            None => DenoiseConfig::default(),
        };
        if let Some(a) = self.alpha {
            cfg.alpha = a;
        }
        if let Some(b) = self.block {
            cfg.block = b;
        }
        if let Some(b) = &self.basis {
            cfg.basis = b.parse::<BasisSpec>()?;
        }
        if let Some(e) = &self.estimator {
            cfg.estimator = e
                .parse::<EstimatorKind>()
                .map_err(|e| anyhow::anyhow!("--estimator: {e}"))?;
        }
        if let Some(s) = self.sigma {
            cfg.sigma = Some(s);
        }
        if let Some(n) = &self.noise {
            cfg.noise = n.parse().map_err(|e| anyhow::anyhow!("--noise: {e}"))?;
        }
        if let Some(r) = self.ron {
            cfg.detector.ron = r;
        }
        if let Some(g) = self.em_gain {
            if !(g.is_finite() && g >= 1.0) {
                bail!("--em-gain must be finite and ≥ 1, got {g}");
            }
            if g > 1.0 {
                cfg.detector.excess_factor = 2.0;
                cfg.detector.ron /= g;
            }
        }
        if let Some(d) = self.dark {
            cfg.detector.dark = d;
        }
        if let Some(b) = self.background {
            cfg.detector.background = b;
        }
        if let Some(p) = &self.pupils {
            cfg.pupils = p.parse().map_err(|e| anyhow::anyhow!("--pupils: {e}"))?;
        }
        if let Some(p) = &self.pilot {
            cfg.pilot = match p.as_str() {
                "smooth" => tetrad_denoise::PilotKind::Smooth,
                "previous" => tetrad_denoise::PilotKind::Previous,
                "mean" => tetrad_denoise::PilotKind::Mean,
                other => bail!("--pilot: unknown pilot '{other}' (smooth, previous, mean)"),
            };
        }
        if let Some(a) = &self.alpha_scheme {
            cfg.alpha_scheme = tetrad_experiments::control::parse_alpha_scheme(a)?;
        }
        cfg.validate()?;
        Ok(cfg)
    }

    /// A rayon pool with `--threads` workers (default: all cores).
    pub(crate) fn pool(&self) -> Result<rayon::ThreadPool> {
        let mut b = rayon::ThreadPoolBuilder::new();
        if let Some(t) = self.threads {
            if t == 0 {
                bail!("--threads must be ≥ 1");
            }
            b = b.num_threads(t);
        }
        Ok(b.build()?)
    }
}

/// `--calibration-cache off` was given.
static CALIBRATION_CACHE_OFF: std::sync::atomic::AtomicBool =
    std::sync::atomic::AtomicBool::new(false);

/// Apply `--calibration-cache DIR|off` for the command.
pub(crate) fn choose_calibration_cache(choice: Option<&Path>) {
    use std::sync::atomic::Ordering;
    match choice {
        Some(p) if p == Path::new("off") => CALIBRATION_CACHE_OFF.store(true, Ordering::Relaxed),
        Some(dir) => tetrad_experiments::run::set_calibration_cache(Some(dir)),
        None => {}
    }
}

/// The calibration cache of a command with a run folder: `RUNS/calibration`, unless
/// `--calibration-cache` chose another folder or `off`.
pub(crate) fn default_calibration_cache(runs: &Path) {
    use std::sync::atomic::Ordering;
    if !CALIBRATION_CACHE_OFF.load(Ordering::Relaxed)
        && tetrad_experiments::run::calibration_cache().is_none()
    {
        tetrad_experiments::run::set_calibration_cache(Some(&runs.join("calibration")));
    }
}

/// Check every pixel of every frame before any work, so errors name the frame.
pub(crate) fn check_frames(frames: &Array3<f32>, path: &Path) -> Result<()> {
    for (i, f) in frames.axis_iter(Axis(0)).enumerate() {
        if let Some(((r, c), v)) = f.indexed_iter().find(|(_, v)| !v.is_finite()) {
            bail!(
                "{}: frame {i}, pixel (row {r}, col {c}) is not finite ({v})",
                path.display()
            );
        }
    }
    Ok(())
}

/// A progress bar of `n` items counted in `unit`, labelled `msg` (either may be empty).
pub(crate) fn progress_bar(n: u64, msg: &str, unit: &str) -> ProgressBar {
    let label = if msg.is_empty() { "" } else { "{msg} " };
    let unit = if unit.is_empty() {
        String::new()
    } else {
        format!(" {unit}")
    };
    let pb = ProgressBar::new(n);
    pb.set_style(
        ProgressStyle::with_template(&format!(
            "{label}{{bar:40}} {{pos}}/{{len}}{unit} {{elapsed}} (eta {{eta}})"
        ))
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    pb.set_message(msg.to_string());
    pb
}

/// A rayon pool with `threads` workers (default: all cores).
pub(crate) fn pool(threads: Option<usize>) -> Result<rayon::ThreadPool> {
    let mut b = rayon::ThreadPoolBuilder::new();
    if let Some(t) = threads {
        if t == 0 {
            bail!("--threads must be ≥ 1");
        }
        b = b.num_threads(t);
    }
    Ok(b.build()?)
}

/// One loop run with optional recordings.
pub(crate) fn run_loop_with(
    cfg: &ScaoConfig,
    denoise: Option<&DenoiseConfig>,
    label: &str,
    options: &RunOptions,
) -> Result<(tetrad_sim::RunResult, (f64, f64), Recordings)> {
    let pb = progress_bar(cfg.run.iterations as u64, label, "steps");
    // the calibration (interaction matrix) comes before the first step: say so, and start the
    // clock of the estimate at the first step
    pb.set_message(format!("{label} (calibrating)"));
    pb.tick();
    let mut first = true;
    let mut tick = |_: usize| {
        if first {
            first = false;
            pb.set_message(label.to_string());
            pb.reset_eta();
        }
        pb.inc(1)
    };
    let out = tetrad_experiments::run::run_loop(cfg, denoise, options, label, &mut [&mut tick])?;
    pb.finish_and_clear();
    Ok((out.result, out.calibration_s, out.recordings))
}

/// One loop run.
pub(crate) fn run_loop(
    cfg: &ScaoConfig,
    denoise: Option<&DenoiseConfig>,
    label: &str,
) -> Result<(tetrad_sim::RunResult, (f64, f64))> {
    let (r, c, _) = run_loop_with(cfg, denoise, label, &RunOptions::default())?;
    Ok((r, c))
}

/// A slope normalisation by name: frame, mean, calibrated.
pub(crate) fn parse_normalisation(n: &str) -> Result<tetrad_sim::Normalisation> {
    tetrad_experiments::simulate::parse_normalisation(n)
}

/// The loop-mode options of `denoise`, `bench denoise` and `simulate` (the filter config's
/// `loop_*` and `temporal*` keys; any of them turns the loop mode on).
#[derive(Args, Clone, Debug, Default)]
pub(crate) struct LoopOpts {
    /// Loop mode: frames as a time series, in order; a translation's block matches are reused
    /// while younger than R frames and σ̂ is re-estimated every R frames (1 = every frame:
    /// the per-frame filter's bits). Config key `loop_refresh`.
    #[arg(long, value_name = "R")]
    pub(crate) loop_mode: Option<usize>,
    /// Loop mode: σ̂ re-estimated every S frames instead (config key `loop_sigma_refresh`).
    #[arg(long, value_name = "S")]
    pub(crate) loop_sigma_refresh: Option<usize>,
    /// Loop mode: one translation per frame, the translations in turn (`loop_rotate`).
    #[arg(long)]
    pub(crate) loop_rotate: bool,
    /// Spatio-temporal groups: blocks of the previous L frames at the matched positions join
    /// each group (causal; config key `temporal`).
    #[arg(long, value_name = "L")]
    pub(crate) temporal: Option<usize>,
    /// Spatio-temporal groups: matched positions P that bring their earlier blocks (the mix;
    /// `temporal_positions`, default group_size / (L + 1)).
    #[arg(long, value_name = "P")]
    pub(crate) temporal_positions: Option<usize>,
}

impl LoopOpts {
    /// Apply the options to a filter config, and check it.
    pub(crate) fn apply(&self, cfg: &mut DenoiseConfig) -> Result<()> {
        tetrad_experiments::simulate::LoopKeys {
            loop_refresh: self.loop_mode,
            loop_sigma_refresh: self.loop_sigma_refresh,
            loop_rotate: self.loop_rotate,
            temporal: self.temporal,
            temporal_positions: self.temporal_positions,
        }
        .apply(cfg)
    }
}

/// A study's progress as progress bars on stderr: one bar per stage, cleared when it ends; the
/// study's notes are printed.
#[derive(Default)]
pub(crate) struct Bars {
    bar: std::sync::Mutex<Option<ProgressBar>>,
}

impl Bars {
    fn with(&self, f: impl FnOnce(&ProgressBar)) {
        if let Some(pb) = self.bar.lock().unwrap_or_else(|e| e.into_inner()).as_ref() {
            f(pb);
        }
    }
}

impl tetrad_experiments::progress::Progress for Bars {
    fn stage(&self, label: &str, len: u64) {
        let mut bar = self.bar.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(old) = bar.take() {
            old.finish_and_clear();
        }
        *bar = Some(progress_bar(len, label, ""));
    }
    fn set_length(&self, len: u64) {
        self.with(|pb| pb.set_length(len));
    }
    fn set_position(&self, pos: u64) {
        self.with(|pb| pb.set_position(pos));
    }
    fn message(&self, msg: &str) {
        self.with(|pb| pb.set_message(msg.to_string()));
    }
    fn inc(&self) {
        self.with(|pb| pb.inc(1));
    }
    fn finish(&self) {
        if let Some(pb) = self.bar.lock().unwrap_or_else(|e| e.into_inner()).take() {
            pb.finish_and_clear();
        }
    }
    fn note(&self, line: &str) {
        match self.bar.lock().unwrap_or_else(|e| e.into_inner()).as_ref() {
            Some(pb) => pb.suspend(|| eprintln!("{line}")),
            None => eprintln!("{line}"),
        }
    }
}

/// The text of a loop-configuration override file (`--config`), if one is given.
pub(crate) fn read_overrides(path: Option<&Path>) -> Result<Option<String>> {
    path.map(|p| std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display())))
        .transpose()
}

/// A path as given if it exists, else relative to the repository root (the shipped presets
/// work from any folder).
pub(crate) fn repo_path(p: &Path) -> PathBuf {
    if p.exists() {
        p.to_path_buf()
    } else {
        tetrad_experiments::loop_run::repo_root().join(p)
    }
}
