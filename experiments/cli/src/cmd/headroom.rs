//! `tetrad experiment headroom`: the estimation limit of each mode at the loop's operating
//! points ([`tetrad_experiments::headroom`]).

use std::path::PathBuf;

use anyhow::{Context, Result};
use tetrad_experiments::headroom::{Headroom, NamedFilter};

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
    /// A further frame processor to score, `NAME=FILE.toml` (a filter config, e.g. a `kl:`
    /// whole-frame KL basis); repeatable.
    #[arg(long = "filter", value_name = "NAME=FILE")]
    filters: Vec<String>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
}

/// `tetrad experiment headroom`: the study with progress bars; prints the tables and writes
/// them with the JSON and the per-mode plots.
pub fn run(a: &Args) -> Result<()> {
    let mut extra_filters = Vec::new();
    for f in &a.filters {
        let Some((name, file)) = f.split_once('=') else {
            anyhow::bail!("--filter {f}: expected NAME=FILE.toml");
        };
        let text =
            std::fs::read_to_string(file).with_context(|| format!("--filter {name}: {file}"))?;
        let config = tetrad_denoise::DenoiseConfig::from_toml_str(&text)
            .with_context(|| format!("--filter {name}: {file}"))?;
        extra_filters.push(NamedFilter {
            name: name.to_string(),
            config,
        });
    }
    let study = Headroom {
        mags: a.mags.clone(),
        iterations: a.iterations,
        discard: a.discard,
        states: a.states,
        seed: a.seed,
        check_loops: !a.no_check_loops,
        extra_filters,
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
