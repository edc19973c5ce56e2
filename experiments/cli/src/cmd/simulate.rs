//! `tetrad simulate`: run the SCAO closed loop, noisy or with the denoiser as frame processor.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use tetrad_experiments::npy::write_bytes_atomic;
use tetrad_experiments::simulate::{
    FilterOptions, LoopKeys, ProcessorChoice, SimulateSpec, result_json,
};
use tetrad_io::write_f32_atomic;
use tetrad_sim::RunOptions;

use super::common::{pool, run_loop_with};

/// Options of `tetrad simulate`.
#[derive(clap::Args, Clone, Debug)]
pub struct Args {
    /// Built-in preset.
    #[arg(long, default_value = "vlt-paper")]
    preset: String,
    /// Guide-star magnitude.
    #[arg(long)]
    mag: Option<f64>,
    /// Loop rate (Hz).
    #[arg(long)]
    freq: Option<f64>,
    /// Read-out noise (e-).
    #[arg(long)]
    ron: Option<f64>,
    /// Controlled KL modes (default: the paper's Table 2).
    #[arg(long)]
    modes: Option<usize>,
    /// Modulation radius (λ/D).
    #[arg(long)]
    modulation: Option<f64>,
    /// Fried parameter at 500 nm (m).
    #[arg(long)]
    r0: Option<f64>,
    /// Loop steps.
    #[arg(long)]
    iterations: Option<usize>,
    /// Steps left out of the statistics.
    #[arg(long)]
    discard: Option<usize>,
    /// Seed: atmosphere seed S, noise seed S + 1.
    #[arg(long)]
    seed: Option<u64>,
    /// Frame processor: none or paper (the denoiser).
    #[arg(long, default_value = "none")]
    denoise: String,
    /// Denoiser α (with --denoise paper).
    #[arg(long)]
    alpha: Option<f64>,
    /// The denoiser's loop mode (with --denoise paper).
    #[command(flatten)]
    loop_opts: super::common::LoopOpts,
    /// Denoiser pupil transform (with --denoise paper): frame (default) or hadamard.
    #[arg(long)]
    pupils: Option<String>,
    /// Denoiser basis (with --denoise paper): bior1.5 (default), bior4.4, haar, dct,
    /// pca:FILE.npz, dict:FILE.npz, kl:FILE.npz.
    #[arg(long)]
    basis: Option<String>,
    /// Denoiser noise model (with --denoise paper): global, map, gat, fit; the detector keys
    /// of map and gat come from the loop's detector.
    #[arg(long)]
    noise: Option<String>,
    /// Noise estimator of the global model: paper, chen, mad.
    #[arg(long)]
    estimator: Option<String>,
    /// Fixed noise σ in e- (skips the estimator).
    #[arg(long)]
    sigma: Option<f64>,
    /// Pilot of the map and fit models: smooth, previous (the loop's previous denoised frame),
    /// mean (running mean of the loop's raw frames).
    #[arg(long)]
    pilot: Option<String>,
    /// α scheme: global (the --alpha), table:FILE (by = "flux"|"magnitude", points), per-mode:FILE
    /// (alphas, one per controlled mode; 0 = noisy frame).
    #[arg(long)]
    alpha_scheme: Option<String>,
    /// Filter config (TOML, any keys of the filter config); the options above override it.
    #[arg(long)]
    filter_config: Option<PathBuf>,
    /// Controller: integrator (control.gain), gains:FILE (gains = [...] per mode), omgi
    /// (per-mode gains from a training run on seed 1000), `close[:FILE]` (CLOSE online gains),
    /// and the pseudo-open-loop predictive controllers `polc`, `kalman`, `predictor[-N]` and
    /// `predictor[-N]-online` (its coefficients updated online by recursive least squares),
    /// fitted from two training runs on seed 1000 under the loop's own controller (use them
    /// with --tuned), or `polc:FILE`, `kalman:FILE`, `predictor:FILE` (a saved fit).
    #[arg(long)]
    controller: Option<String>,
    /// Save the controller the run used (TOML; e.g. a fitted predictive controller, for
    /// `--controller kalman:FILE`), written atomically.
    #[arg(long)]
    save_controller: Option<PathBuf>,
    /// Slope normalisation: frame (default), mean (running mean flux), calibrated.
    #[arg(long)]
    normalisation: Option<String>,
    /// Modal measurement: slopes (default: slopes and the least-squares reconstructor) or
    /// pixel-wls (the pixel-domain weighted least squares about the flat wavefront).
    #[arg(long)]
    measurement: Option<String>,
    /// Tuned profiles (e.g. sim/presets/vlt-paper-tuned.toml): the profile of the --denoise side
    /// nearest the magnitude sets modes, per-mode gains, normalisation (and α).
    #[arg(long)]
    tuned: Option<PathBuf>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Loop configuration overrides (TOML, any subset of the preset's keys).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Also save the long-exposure K-band PSF (.npy or FITS by extension, centred, in units of
    /// the diffraction-limited peak; λ/(4D) pixels); its peak is reported as
    /// `sr_long_exposure_k_peak`.
    #[arg(long)]
    psf: Option<PathBuf>,
    /// Also save the residual's coefficients on all modes of the basis at every step
    /// (.npy or FITS by extension, [steps, modes], m RMS).
    #[arg(long)]
    kl_coefficients: Option<PathBuf>,
    /// Result file (JSON, written atomically).
    #[arg(long)]
    out: PathBuf,
}

impl Args {
    /// The run's options for the library ([`SimulateSpec`]); the overrides file's text is read
    /// by the caller.
    fn spec(&self, overrides: Option<String>) -> SimulateSpec {
        let lo = &self.loop_opts;
        SimulateSpec {
            preset: self.preset.clone(),
            overrides: overrides.map(|text| {
                let name = self
                    .config
                    .as_ref()
                    .map(|p| format!("config {}", p.display()))
                    .unwrap_or_else(|| format!("preset {}", self.preset));
                (name, text)
            }),
            mag: self.mag,
            freq: self.freq,
            ron: self.ron,
            modes: self.modes,
            modulation: self.modulation,
            r0: self.r0,
            iterations: self.iterations,
            discard: self.discard,
            seed: self.seed,
            // set by `processor` once the loop config is read (the CLI's order of errors)
            processor: ProcessorChoice::Noisy,
            filter: FilterOptions {
                filter_config: self.filter_config.clone(),
                alpha: self.alpha,
                loop_keys: LoopKeys {
                    loop_refresh: lo.loop_mode,
                    loop_sigma_refresh: lo.loop_sigma_refresh,
                    loop_rotate: lo.loop_rotate,
                    temporal: lo.temporal,
                    temporal_positions: lo.temporal_positions,
                },
                pupils: self.pupils.clone(),
                basis: self.basis.clone(),
                noise: self.noise.clone(),
                estimator: self.estimator.clone(),
                sigma: self.sigma,
                pilot: self.pilot.clone(),
                alpha_scheme: self.alpha_scheme.clone(),
            },
            controller: self.controller.clone(),
            normalisation: self.normalisation.clone(),
            measurement: self.measurement.clone(),
            tuned: self.tuned.clone(),
        }
    }

    /// `--denoise`.
    fn processor(&self) -> Result<ProcessorChoice> {
        Ok(match self.denoise.as_str() {
            "none" => ProcessorChoice::Noisy,
            "paper" => ProcessorChoice::Paper,
            other => bail!("--denoise: unknown processor '{other}' (none, paper)"),
        })
    }
}

/// The command-line option of a [`FilterOptions`] field.
fn option_name(field: &str) -> String {
    match field {
        "loop_keys" => "--loop-mode/--loop-rotate/--temporal".into(),
        "processor=paper" => "--denoise paper".into(),
        f => format!("--{}", f.replace('_', "-")),
    }
}

/// `tetrad simulate`: writes the result file (JSON) and prints a summary on stderr.
pub fn run(a: &Args) -> Result<()> {
    // refuse an output type we cannot write before running the loop
    for p in [&a.psf, &a.kl_coefficients].into_iter().flatten() {
        tetrad_io::Format::require(p)?;
    }
    let overrides = super::common::read_overrides(a.config.as_deref())?;
    let mut spec = a.spec(overrides);
    let mut cfg = spec.loop_config()?;
    if a.iterations.is_some() && a.discard.is_none() {
        eprintln!(
            "{} steps, the first {} left out of the statistics (--discard to change)",
            cfg.run.iterations, cfg.run.discard
        );
    }
    spec.processor = a.processor()?;
    let (denoise, training) =
        spec.setup(&mut cfg, &option_name, &mut |n: String| eprintln!("{n}"))?;
    let pool = pool(a.threads)?;
    pool.install(|| {
        tetrad_experiments::simulate::train(
            &mut cfg,
            denoise.as_ref(),
            &training,
            &mut |n: String| eprintln!("{n}"),
        )
    })?;
    if let Some(path) = &a.save_controller {
        let text = tetrad_experiments::predictive::controller_toml(&cfg.control.controller)?;
        write_bytes_atomic(path, text.as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
    }
    let options = RunOptions {
        psf_padding: a.psf.as_ref().map(|_| 4),
        kl_coefficients: a.kl_coefficients.as_ref().map(|_| usize::MAX),
        ..RunOptions::default()
    };
    let (r, cal, rec) = pool.install(|| {
        run_loop_with(
            &cfg,
            denoise.as_ref(),
            &format!("mag {}", cfg.run.magnitude),
            &options,
        )
    })?;
    let mut psf_peak = None;
    if let (Some(path), Some((side, psf))) = (&a.psf, &rec.psf) {
        write_f32_atomic(
            path,
            &[*side as u64, *side as u64],
            psf.iter().map(|&v| v as f32),
        )?;
        psf_peak = Some(psf.iter().copied().fold(0.0, f64::max));
    }
    if let (Some(path), Some((n, c))) = (&a.kl_coefficients, &rec.kl_coefficients) {
        let steps = c.len() / (*n).max(1);
        write_f32_atomic(path, &[steps as u64, *n as u64], c.iter().copied())?;
    }
    let doc = result_json(&r, cal, &cfg, denoise.as_ref(), psf_peak)?;
    write_bytes_atomic(&a.out, serde_json::to_string_pretty(&doc)?.as_bytes())
        .with_context(|| format!("writing {}", a.out.display()))?;
    if let Some(step) = r.diverged_step {
        eprintln!("the loop diverged at step {step} and was stopped (SR reported as 0)");
    }
    eprintln!(
        "mag {}: SR(2.2 µm, Maréchal) {:.3}, SR(K, long exposure) {:.3}, residual {:.1} nm RMS, {} modes, {:.2} ms/step, calibration {:.2} s (interaction matrix {:.2} s) -> {}",
        cfg.run.magnitude,
        r.sr_marechal_2200nm,
        r.sr_long_exposure_k,
        r.residual_rms_nm,
        r.modes,
        r.ms_per_iteration_median,
        cal.0,
        cal.1,
        a.out.display()
    );
    Ok(())
}
