//! `tetrad simulate`: run the SCAO closed loop, noisy or with the denoiser as frame processor.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use tetrad_denoise::{BasisSpec, DenoiseConfig, EstimatorKind};
use tetrad_experiments::loop_run::{RunFile, load_config};
use tetrad_experiments::npy::write_bytes_atomic;
use tetrad_io::write_f32_atomic;
use tetrad_sim::{RunOptions, ScaoConfig};

use super::common::{parse_normalisation, pool, run_loop_with};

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
    /// and the pseudo-open-loop predictive controllers `polc`, `kalman`, `predictor[-N]`
    /// (fitted from two training runs on seed 1000 under the loop's own controller: use them
    /// with --tuned) or `polc:FILE`, `kalman:FILE`, `predictor:FILE` (a saved fit).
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

/// What must be trained before the run.
enum Training {
    None,
    Omgi,
    Fit(tetrad_experiments::predictive::PredictiveKind),
}

/// The frame processor, controller, normalisation and tuned profile of `simulate`; returns the
/// denoiser config (None: noisy) and what must be trained first.
fn loop_setup(a: &Args, cfg: &mut ScaoConfig) -> Result<(Option<DenoiseConfig>, Training)> {
    use tetrad_experiments::control::{
        ControllerChoice, TunedFile, apply_profile, loop_filter, parse_alpha_scheme,
        parse_controller,
    };
    let filter_keys = [
        ("--alpha", a.alpha.is_some()),
        ("--loop-mode/--loop-rotate/--temporal", a.loop_opts.any()),
        ("--pupils", a.pupils.is_some()),
        ("--basis", a.basis.is_some()),
        ("--noise", a.noise.is_some()),
        ("--estimator", a.estimator.is_some()),
        ("--sigma", a.sigma.is_some()),
        ("--pilot", a.pilot.is_some()),
        ("--alpha-scheme", a.alpha_scheme.is_some()),
        ("--filter-config", a.filter_config.is_some()),
    ];
    let mut denoise = match a.denoise.as_str() {
        "none" => {
            if let Some((k, _)) = filter_keys.iter().find(|(_, set)| *set) {
                bail!("{k} sets the denoiser: use it with --denoise paper");
            }
            None
        }
        "paper" => {
            let (mut d, own_detector) = match &a.filter_config {
                Some(p) => {
                    let text = std::fs::read_to_string(p)
                        .with_context(|| format!("reading {}", p.display()))?;
                    let d = DenoiseConfig::from_toml_str(&text)
                        .with_context(|| format!("filter config {}", p.display()))?;
                    let has = toml::from_str::<toml::Table>(&text)
                        .map(|t| t.contains_key("detector"))
                        .unwrap_or(false);
                    (d, has)
                }
                None => (DenoiseConfig::default(), false),
            };
            if !own_detector {
                d = loop_filter(cfg, d);
            }
            if let Some(x) = a.alpha {
                d.alpha = x;
            }
            a.loop_opts.apply(&mut d)?;
            if let Some(p) = &a.pupils {
                d.pupils = p.parse().map_err(|e| anyhow::anyhow!("--pupils: {e}"))?;
            }
            if let Some(b) = &a.basis {
                d.basis = b.parse::<BasisSpec>()?;
            }
            if let Some(n) = &a.noise {
                d.noise = n.parse().map_err(|e| anyhow::anyhow!("--noise: {e}"))?;
            }
            if let Some(e) = &a.estimator {
                d.estimator = e
                    .parse::<EstimatorKind>()
                    .map_err(|e| anyhow::anyhow!("--estimator: {e}"))?;
            }
            if let Some(x) = a.sigma {
                d.sigma = Some(x);
            }
            if let Some(p) = &a.pilot {
                d.pilot = match p.as_str() {
                    "smooth" => tetrad_denoise::PilotKind::Smooth,
                    "previous" => tetrad_denoise::PilotKind::Previous,
                    "mean" => tetrad_denoise::PilotKind::Mean,
                    other => bail!("--pilot: unknown pilot '{other}' (smooth, previous, mean)"),
                };
            }
            if let Some(x) = &a.alpha_scheme {
                d.alpha_scheme = parse_alpha_scheme(x)?;
            }
            d.validate()?;
            Some(d)
        }
        other => bail!("--denoise: unknown processor '{other}' (none, paper)"),
    };
    if let Some(path) = &a.tuned {
        let tuned = TunedFile::load(path)?;
        let p = tuned
            .profile(denoise.is_some(), cfg.run.magnitude)
            .with_context(|| format!("tuned file {}: no profile for this side", path.display()))?;
        eprintln!(
            "tuned profile of magnitude {} ({} modes, {:?} normalisation{})",
            p.magnitude,
            p.modes,
            p.normalisation,
            p.alpha.map(|x| format!(", α {x}")).unwrap_or_default()
        );
        apply_profile(cfg, denoise.as_mut(), p);
    }
    if let Some(m) = &a.measurement {
        cfg.control.measurement = match m.as_str() {
            "slopes" => tetrad_sim::Measurement::Slopes,
            "pixel-wls" => tetrad_sim::Measurement::PixelWls,
            other => bail!("--measurement: unknown measurement '{other}' (slopes, pixel-wls)"),
        };
    }
    if let Some(n) = &a.normalisation {
        cfg.control.normalisation = parse_normalisation(n)?;
    }
    let mut training = Training::None;
    if let Some(c) = &a.controller {
        match parse_controller(c)? {
            ControllerChoice::Config(cc) => {
                if let Some(n) = tetrad_experiments::predictive::controller_modes(&cc) {
                    let modes = cfg.control.modes.unwrap_or_else(|| {
                        tetrad_sim::paper_modes(cfg.run.magnitude, cfg.telescope.frequency)
                    });
                    if n != modes {
                        bail!(
                            "--controller {c}: the controller has {n} modes but the loop controls {modes} modes (set --modes {n} or use the --tuned profile it was made for)"
                        );
                    }
                }
                cfg.control.controller = cc;
            }
            ControllerChoice::Omgi => training = Training::Omgi,
            ControllerChoice::Fit(k) => training = Training::Fit(k),
        }
    }
    Ok((denoise, training))
}

/// `tetrad simulate`: writes the result file (JSON) and prints a summary on stderr.
pub fn run(a: &Args) -> Result<()> {
    // refuse an output type we cannot write before running the loop
    for p in [&a.psf, &a.kl_coefficients].into_iter().flatten() {
        tetrad_io::Format::require(p)?;
    }
    let overrides = super::common::read_overrides(a.config.as_deref())?;
    let mut cfg = load_config(&a.preset, overrides.as_deref()).with_context(|| {
        a.config
            .as_ref()
            .map(|p| format!("config {}", p.display()))
            .unwrap_or_else(|| format!("preset {}", a.preset))
    })?;
    if let Some(m) = a.mag {
        cfg.run.magnitude = m;
    }
    if let Some(f) = a.freq {
        if f.is_nan() || f <= 0.0 {
            bail!("--freq must be > 0");
        }
        cfg.telescope.frequency = f;
    }
    if let Some(r) = a.ron {
        cfg.detector.ron = r;
    }
    if a.modes.is_some() {
        cfg.control.modes = a.modes;
    }
    if let Some(m) = a.modulation {
        cfg.pyramid.modulation = m;
    }
    if let Some(r0) = a.r0 {
        cfg.atmosphere.r0 = r0;
    }
    if let Some(n) = a.iterations {
        cfg.run.iterations = n;
    }
    if let Some(d) = a.discard {
        cfg.run.discard = d;
    }
    if let Some(s) = a.seed {
        cfg.run.atmosphere_seed = s;
        cfg.run.noise_seed = s + 1;
    }
    if cfg.run.discard >= cfg.run.iterations {
        bail!(
            "--discard ({}) must be smaller than --iterations ({})",
            cfg.run.discard,
            cfg.run.iterations
        );
    }
    let (denoise, training) = loop_setup(a, &mut cfg)?;
    let pool = pool(a.threads)?;
    match training {
        Training::None => {}
        Training::Omgi => {
            let gains = pool
                .install(|| tetrad_experiments::control::omgi_gains(&cfg, denoise.as_ref()))
                .context("--controller omgi: training run on seed 1000")?;
            cfg.control.controller = tetrad_sim::ControllerConfig::Gains { gains };
        }
        Training::Fit(kind) => {
            eprintln!(
                "fitting {} on the training seed 1000 (two runs)",
                kind.name()
            );
            cfg.control.controller = pool
                .install(|| {
                    tetrad_experiments::predictive::fit_for_loop(&cfg, denoise.as_ref(), kind)
                })
                .with_context(|| format!("--controller {}: training", kind.name()))?;
        }
    }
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
    let file = RunFile::new(&r, cal, &cfg, denoise.as_ref());
    let mut doc = serde_json::to_value(&file)?;
    if let Some(p) = psf_peak {
        doc["sr_long_exposure_k_peak"] = serde_json::json!(p);
    }
    let doc = tetrad_experiments::provenance::stamp(doc);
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
