//! `tetrad tune`: tune the noisy and the denoised loop per magnitude on training seeds.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use tetrad_denoise::DenoiseConfig;
use tetrad_experiments::loop_run::load_config;
use tetrad_experiments::npy::write_bytes_atomic;

use super::common::{parse_normalisation, pool, progress_bar, read_overrides, repo_path};

/// The validation seeds as the file's header names them: `1010`, `1010 and 1020`, `1010, …,
/// 1030`.
fn seed_list(n: usize) -> String {
    let seeds = tetrad_experiments::predictive::validation_seeds(n);
    match seeds[..] {
        [] => String::new(),
        [a] => a.to_string(),
        [a, b] => format!("{a} and {b}"),
        [a, .., b] => format!("{a}, …, {b}"),
    }
}

/// `tetrad tune --predictive-from FILE`.
fn tune_predictive(
    args: &Args,
    from: &std::path::Path,
    filter: &DenoiseConfig,
    command: String,
) -> Result<()> {
    use tetrad_experiments::predictive::{PredictiveKind, PredictiveTuneOptions};
    let kinds = args
        .predictive
        .iter()
        .map(|k| {
            PredictiveKind::parse(k).with_context(|| {
                format!("--predictive: unknown controller '{k}' (polc, kalman, predictor-N, predictor-N-online)")
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let mut tuned = tetrad_experiments::control::TunedFile::load(&repo_path(from))?;
    // the profiles of the magnitudes asked for (--mags; the default keeps the whole file's)
    let keep = |m: f64| args.mags.iter().any(|x| (x - m).abs() < 1e-9);
    tuned.noisy.retain(|p| keep(p.magnitude));
    tuned.paper.retain(|p| keep(p.magnitude));
    if tuned.noisy.is_empty() && tuned.paper.is_empty() {
        bail!(
            "--predictive-from {}: no profile at --mags {:?}",
            from.display(),
            args.mags
        );
    }
    let overrides = read_overrides(args.config.as_deref())?;
    let base = load_config(&args.preset, overrides.as_deref())?;
    let validation_seeds = args.validation_seeds.unwrap_or(1);
    if validation_seeds == 0 {
        bail!("--validation-seeds must be ≥ 1 (the seeds 1010, 1020, …)");
    }
    let opts = PredictiveTuneOptions {
        iterations: args.iterations,
        discard: args.discard,
        kinds,
        validation_seeds,
    };
    let n = (tuned.noisy.len() + tuned.paper.len()) as u64;
    let pb = progress_bar(n, "tuning predictive", "profiles");
    let t0 = Instant::now();
    let out = pool(args.threads)?.install(|| {
        tetrad_experiments::predictive::tune_predictive(
            &base,
            filter,
            &tuned,
            &opts,
            command,
            &|| pb.inc(1),
        )
    })?;
    pb.finish_and_clear();
    let text = format!(
        "# Predictive controllers tuned on the profiles of {} (training seeds 1000 and {} only), made by:\n#   {}\n# in {:.0} s. Apply with `tetrad simulate --tuned FILE`.\n{}",
        from.display(),
        seed_list(validation_seeds),
        out.command,
        t0.elapsed().as_secs_f64(),
        toml::to_string(&out)?
    );
    write_bytes_atomic(&args.out, text.as_bytes())
        .with_context(|| format!("writing {}", args.out.display()))?;
    for (side, list) in [("noisy", &out.noisy), ("paper", &out.paper)] {
        for p in list {
            let tried: Vec<String> = p
                .candidates
                .iter()
                .map(|c| format!("{} {:.3}", c.method, c.validation_sr))
                .collect();
            eprintln!(
                "{side} mag {}: {}, {} modes, validation SR {:.3}{} (candidates: {})",
                p.magnitude,
                p.method,
                p.modes,
                p.validation_sr,
                if validation_seeds > 1 {
                    format!(", mean of {validation_seeds} seeds")
                } else {
                    String::new()
                },
                tried.join(", ")
            );
        }
    }
    eprintln!("wrote {}", args.out.display());
    Ok(())
}

/// Options of `tetrad tune`.
#[derive(clap::Args)]
pub struct Args {
    /// Built-in preset.
    #[arg(long, default_value = "vlt-paper")]
    preset: String,
    /// Magnitudes.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "14,14.5,15,15.5,16,16.5,17"
    )]
    mags: Vec<f64>,
    /// Loop steps of every training run.
    #[arg(long, default_value_t = 1000)]
    iterations: usize,
    /// Steps discarded.
    #[arg(long, default_value_t = 200)]
    discard: usize,
    /// Candidate α of the denoised loop.
    #[arg(long, value_delimiter = ',', default_value = "1,1.75,2.5")]
    alphas: Vec<f64>,
    /// Candidate settings of the filter's Wiener stage (BM3D's second stage) for the denoised
    /// OMGI chains, each with every α (`false,true` doubles them; `false` is the tuner before
    /// the Wiener stage). The profile records the winner's (`wiener = true`).
    #[arg(long, value_delimiter = ',', default_value = "false,true")]
    wiener: Vec<bool>,
    /// Slope normalisations tried on the noisy loop (frame, mean, calibrated).
    #[arg(long, value_delimiter = ',', default_value = "frame,mean")]
    normalisations: Vec<String>,
    /// Modes reconstructed in the telemetry runs: this factor × Table 2 (at least 30).
    #[arg(long, default_value_t = 2.0)]
    mode_factor: f64,
    /// Gains below this end the controlled modes.
    #[arg(long, default_value_t = 0.02)]
    gain_floor: f64,
    /// Scalar gains tried on the noisy loop (Table-2 modes).
    #[arg(long, value_delimiter = ',', default_value = "0.1,0.2,0.3")]
    noisy_gains: Vec<f64>,
    /// Scalar gains tried on the denoised loop (Table-2 modes).
    #[arg(long, value_delimiter = ',', default_value = "0.4,0.6,0.8")]
    paper_gains: Vec<f64>,
    /// The denoised loop's filter config (TOML; default: the paper's filter), e.g. a loop mode
    /// or spatio-temporal groups; the candidate α replace its `alpha`.
    #[arg(long)]
    filter_config: Option<PathBuf>,
    /// Loop-mode options of the denoised loop's filter (override the filter config).
    #[command(flatten)]
    loop_opts: super::common::LoopOpts,
    /// Tune predictive controllers on top of this tuned file instead (e.g.
    /// sim/presets/vlt-paper-tuned.toml): for every profile, its OMGI integrator against the
    /// fitted controllers of --predictive, validated on the training seed 1010 (or the mean
    /// over --validation-seeds seeds); --mags (the profiles kept), --iterations, --discard,
    /// --filter-config and the loop-mode options apply, the other options do not.
    #[arg(long)]
    predictive_from: Option<PathBuf>,
    /// Candidate predictive controllers of --predictive-from: polc, kalman, predictor-N,
    /// predictor-N-online (the order-N predictor with the online RLS update).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "polc,kalman,predictor-32"
    )]
    predictive: Vec<String>,
    /// Validation seeds of --predictive-from (≥ 1; default 1): each candidate's validation SR
    /// is its mean over the training seeds 1010, 1020, … (one more loop per seed and
    /// candidate), and a predictive controller replaces the integrator only where its mean
    /// paired gain over it reaches 2/√n SR points (the noise of an n-seed mean; the best mean
    /// among those).
    #[arg(long)]
    validation_seeds: Option<usize>,
    /// Loop configuration overrides (TOML, any subset of the preset's keys), e.g. boiling
    /// turbulence; with --predictive-from.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Output TOML (written atomically).
    #[arg(long)]
    out: PathBuf,
}

/// `tetrad tune`: writes the tuned profiles (TOML) and prints them on stderr.
pub fn run(args: &Args) -> Result<()> {
    let opts = tetrad_experiments::control::TuneOptions {
        mags: args.mags.clone(),
        iterations: args.iterations,
        discard: args.discard,
        alphas: args.alphas.clone(),
        wiener: args.wiener.clone(),
        normalisations: args
            .normalisations
            .iter()
            .map(|n| parse_normalisation(n))
            .collect::<Result<_>>()?,
        mode_factor: args.mode_factor,
        gain_floor: args.gain_floor,
        noisy_gains: args.noisy_gains.clone(),
        paper_gains: args.paper_gains.clone(),
    };
    let (preset, threads, out) = (args.preset.as_str(), args.threads, args.out.as_path());
    if opts.discard >= opts.iterations {
        bail!("--discard must be smaller than --iterations");
    }
    if let Some(m) = opts.mags.iter().find(|m| !m.is_finite()) {
        bail!("--mags: {m} is not finite");
    }
    if let Some(a) = opts.alphas.iter().find(|a| !(a.is_finite() && **a > 0.0)) {
        bail!("--alphas: {a} must be finite and > 0");
    }
    if let Some(g) = opts
        .noisy_gains
        .iter()
        .chain(&opts.paper_gains)
        .find(|g| !(g.is_finite() && **g >= 0.0))
    {
        bail!("--noisy-gains / --paper-gains: {g} must be finite and ≥ 0");
    }
    let base = load_config(preset, None)?;
    let mut filter = match &args.filter_config {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            DenoiseConfig::from_toml_str(&text)
                .with_context(|| format!("filter config {}", p.display()))?
        }
        None => DenoiseConfig::default(),
    };
    args.loop_opts.apply(&mut filter)?;
    if filter.loop_config().is_some() {
        // a loop mode out of its scope fails here, not after the noisy loop's chains
        tetrad_denoise::LoopDenoiser::from_denoiser(tetrad_denoise::Denoiser::new(filter.clone())?)
            .context("the denoised loop's filter (loop mode)")?;
    }
    let command = std::env::args().collect::<Vec<_>>().join(" ");
    if let Some(from) = &args.predictive_from {
        return tune_predictive(args, from, &filter, command);
    }
    if args.config.is_some() {
        bail!("--config goes with --predictive-from");
    }
    if args.validation_seeds.is_some() {
        bail!("--validation-seeds goes with --predictive-from");
    }
    let chains = opts.mags.len()
        * (opts.normalisations.len()
            + opts.alphas.len() * opts.wiener.len().max(1)
            + opts.noisy_gains.len()
            + 2 * opts.paper_gains.len()
            + 1);
    let fixed = opts.mags.len() * (1 + opts.alphas.len());
    let pb = progress_bar((chains + fixed) as u64, "tuning", "chains/runs");
    let t0 = Instant::now();
    let tuned = pool(threads)?.install(|| {
        tetrad_experiments::control::tune(&base, &filter, &opts, command, &|| pb.inc(1))
    })?;
    pb.finish_and_clear();
    let text = format!(
        "# Tuned profiles of the {preset} loop (training seeds 1000 and 1010 only), made by:\n#   {}\n# in {:.0} s. Apply with `tetrad simulate --tuned FILE`.\n{}",
        tuned.command,
        t0.elapsed().as_secs_f64(),
        toml::to_string(&tuned)?
    );
    write_bytes_atomic(out, text.as_bytes())
        .with_context(|| format!("writing {}", out.display()))?;
    for (side, list) in [
        ("noisy", &tuned.noisy),
        ("paper", &tuned.paper),
        ("hybrid", &tuned.hybrid),
    ] {
        for p in list {
            eprintln!(
                "{side} mag {}: {}{}, {} modes, {:?}, α {:?}, validation SR {:.3}, modal gain {:.2}",
                p.magnitude,
                p.method,
                if p.wiener { " (wiener)" } else { "" },
                p.modes,
                p.normalisation,
                p.alpha,
                p.validation_sr,
                p.modal_gain
            );
        }
    }
    eprintln!("wrote {}", out.display());
    Ok(())
}
