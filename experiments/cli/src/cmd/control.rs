//! `tetrad experiment control`: paired closed loops with fixed and tuned modal control.

use std::path::PathBuf;

use anyhow::{Result, bail};
use tetrad_experiments::loop_run::load_config;

use super::common::{pool, progress_bar, read_overrides, repo_path};

/// Options of `tetrad experiment control`.
#[derive(clap::Args)]
pub struct Args {
    /// Output folder (control.md, control.json, PNGs).
    #[arg(long, default_value = "tetrad-control")]
    out: PathBuf,
    /// Tuned profiles (from `tetrad tune`).
    #[arg(long, default_value = "sim/presets/vlt-paper-tuned.toml")]
    tuned: PathBuf,
    /// Magnitudes.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "14,14.5,15,15.5,16,16.5,17"
    )]
    mags: Vec<f64>,
    /// Evaluation seeds (< 1000).
    #[arg(long, value_delimiter = ',', default_value = "1,11,21")]
    seeds: Vec<u64>,
    /// Loop steps.
    #[arg(long, default_value_t = 1000)]
    iterations: usize,
    /// Steps discarded.
    #[arg(long, default_value_t = 200)]
    discard: usize,
    /// Magnitude of the residual variance per mode plot.
    #[arg(long, default_value_t = 15.0)]
    variance_mag: f64,
    /// Predictive profiles (from `tetrad tune --predictive-from`, e.g.
    /// sim/presets/vlt-paper-predictive.toml): adds K (noisy) and L (denoised).
    #[arg(long)]
    predictive: Option<PathBuf>,
    /// Loop configuration overrides (TOML, any subset of the preset's keys), e.g. boiling
    /// turbulence (`[atmosphere] boiling = 0.99`).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Run folder (default OUT/runs): every loop's outcome is kept there, so a killed run
    /// resumes where it stopped and a rerun reuses the finished loops.
    #[arg(long)]
    runs: Option<PathBuf>,
}

/// `tetrad experiment control`: writes the results in `--out` and prints the table.
pub fn run(args: &Args) -> Result<()> {
    let opts = tetrad_experiments::control_experiment::ControlOptions {
        mags: args.mags.clone(),
        seeds: args.seeds.clone(),
        iterations: args.iterations,
        discard: args.discard,
        variance_mag: args.variance_mag,
        variance_modes: 200,
        predictive: None,
    };
    let mut opts = opts;
    if let Some(p) = &args.predictive {
        opts.predictive = Some(tetrad_experiments::control::TunedFile::load(&repo_path(p))?);
    }
    let (tuned_path, threads, out) = (args.tuned.as_path(), args.threads, args.out.as_path());
    if opts.discard >= opts.iterations {
        bail!("--discard must be smaller than --iterations");
    }
    if let Some(s) = opts.seeds.iter().find(|s| **s >= 1000) {
        bail!("--seeds: {s} is a training seed (≥ 1000); evaluation seeds must be < 1000");
    }
    let tuned = tetrad_experiments::control::TunedFile::load(&repo_path(tuned_path))?;
    let overrides = read_overrides(args.config.as_deref())?;
    let base = load_config("vlt-paper", overrides.as_deref())?;
    let per_point = tetrad_experiments::control_experiment::labels(&opts).len();
    let n = opts.mags.len() * opts.seeds.len() * per_point
        + opts.seeds.len() * usize::from(opts.mags.contains(&opts.variance_mag));
    let runs = args.runs.clone().unwrap_or_else(|| out.join("runs"));
    super::common::default_calibration_cache(&runs);
    let pb = progress_bar(n as u64, "control", "loops");
    let md = pool(threads)?.install(|| {
        tetrad_experiments::control_experiment::run_resumable(
            &base,
            &tuned,
            tuned_path,
            &opts,
            out,
            Some(&runs),
            &|| pb.inc(1),
        )
    })?;
    pb.finish_and_clear();
    println!("{md}");
    Ok(())
}
