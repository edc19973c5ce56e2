//! `tetrad experiment headroom`: the estimation limit of each mode at the loop's operating
//! points ([`tetrad_experiments::headroom`]).

use std::path::PathBuf;

use anyhow::{Context, Result};
use tetrad_experiments::headroom::Headroom;

use super::common::{Bars, pool};

/// Options of `tetrad experiment headroom`.
#[derive(clap::Args)]
pub struct Args {
    /// Output folder (headroom.md, headroom.json, headroom_MAG.png).
    #[arg(long)]
    out: PathBuf,
    /// Guide-star magnitudes.
    #[arg(long, value_delimiter = ',', default_value = "14,15,15.5,16,16.5")]
    mags: Vec<f64>,
    /// Loop steps per magnitude.
    #[arg(long, default_value_t = 1000)]
    iterations: usize,
    /// Steps discarded before recording.
    #[arg(long, default_value_t = 200)]
    discard: usize,
    /// Operating points per magnitude for the bounds.
    #[arg(long, default_value_t = 16)]
    states: usize,
    /// Seed (training seeds only, ≥ 1000).
    #[arg(long, default_value_t = 1000)]
    seed: u64,
    /// Skip the check loop through the best denoiser under its OMGI gains.
    #[arg(long)]
    no_check_loops: bool,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
}

/// `tetrad experiment headroom`: the study with progress bars; prints the tables and writes
/// them with the JSON and the per-mode plots.
pub fn run(a: &Args) -> Result<()> {
    let study = Headroom {
        mags: a.mags.clone(),
        iterations: a.iterations,
        discard: a.discard,
        states: a.states,
        seed: a.seed,
        check_loops: !a.no_check_loops,
    };
    study.check()?;
    let pool = pool(a.threads)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let report = pool.install(|| study.run(&Bars::default()))?;
    print!("{}", report.markdown());
    report.write(&a.out)?;
    eprintln!(
        "wrote {}/headroom.{{md,json}} and the plots",
        a.out.display()
    );
    Ok(())
}
