//! `tetrad experiment compare-noise`: the noise models on the OOPAO frames and our loop's frames.

use std::path::PathBuf;

use anyhow::{Context, Result};
use tetrad_experiments::compare_noise::CompareNoise;

use super::common::{Bars, pool};

/// Options of `tetrad experiment compare-noise`.
#[derive(clap::Args)]
pub struct Args {
    /// Output folder (compare_noise.md, .json, .png).
    #[arg(long, default_value = "tetrad-compare-noise")]
    out: PathBuf,
    /// Loop steps per loop case (the first 50 are discarded).
    #[arg(long, default_value_t = 150)]
    iterations: usize,
    /// OOPAO frames per magnitude (≤ 200).
    #[arg(long, default_value_t = 200)]
    frames: usize,
    /// Threshold factor α of every model.
    #[arg(long, default_value_t = 1.75)]
    alpha: f64,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Run folder (default OUT/runs): the scores of each case are kept there, so a killed run
    /// resumes and a rerun reuses the finished cases.
    #[arg(long)]
    runs: Option<PathBuf>,
}

/// `tetrad experiment compare-noise`, on a pool of `--threads` workers: the study
/// ([`CompareNoise`]) with a progress bar; prints the table and writes it with the JSON and
/// the plot.
pub fn run(args: &Args) -> Result<()> {
    let pool = pool(args.threads)?;
    let runs = args.runs.clone().unwrap_or_else(|| args.out.join("runs"));
    let study = CompareNoise {
        iterations: args.iterations,
        frames: args.frames,
        alpha: args.alpha,
    };
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let report = pool.install(|| study.run(Some(&runs), &Bars::default()))?;
    print!("{}", report.markdown());
    report.write(&args.out)?;
    eprintln!("wrote {}/compare_noise.{{md,json,png}}", args.out.display());
    Ok(())
}
