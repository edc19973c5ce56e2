//! `tetrad evaluate`: score the denoiser on the bundled OOPAO frames.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use tetrad_denoise::Denoiser;
use tetrad_experiments::npy::write_bytes_atomic;
use tetrad_experiments::reference::{OopaoReference, default_data_dir, score_denoiser};

use super::common::FilterOpts;

/// Options of `tetrad evaluate`.
#[derive(clap::Args)]
pub struct Args {
    /// α values to score (comma separated).
    #[arg(long, value_delimiter = ',', default_value = "1,1.75,2.5,3")]
    alphas: Vec<f64>,
    /// Magnitudes (14, 16).
    #[arg(long, value_delimiter = ',', default_value = "14,16")]
    mags: Vec<u32>,
    /// Folder with the reference data (default: the repository's data/oopao-vlt).
    #[arg(long)]
    data: Option<PathBuf>,
    /// Write the scores and the config as JSON here (atomically).
    #[arg(long)]
    out: Option<PathBuf>,
    #[command(flatten)]
    opts: FilterOpts,
}

/// `tetrad evaluate`.
pub fn run(args: &Args) -> Result<()> {
    let (alphas, mags, data, out, opts) = (
        args.alphas.as_slice(),
        args.mags.as_slice(),
        args.data.clone(),
        args.out.as_deref(),
        &args.opts,
    );
    if let Some(a) = opts.alpha() {
        anyhow::bail!(
            "--alpha {a}: evaluate scores every α of --alphas (default 1,1.75,2.5,3); use --alphas {a}"
        );
    }
    let cfg = opts.config()?;
    let dir = data.unwrap_or_else(default_data_dir);
    let reference =
        OopaoReference::load(&dir).with_context(|| format!("loading {}", dir.display()))?;
    let denoiser = Denoiser::new(cfg.clone())?;
    let pool = opts.pool()?;
    let t0 = Instant::now();
    let mut all = Vec::new();
    for &mag in mags {
        let set = reference.magnitude(mag)?;
        let scores = pool.install(|| score_denoiser(&reference, &set, &denoiser, alphas))?;
        all.extend(scores);
    }
    println!(
        "OOPAO VLT frames, basis {}, estimator {}, block {} ({} frames per magnitude)",
        cfg.basis,
        cfg.sigma
            .map(|s| format!("fixed sigma {s}"))
            .unwrap_or_else(|| cfg.estimator.name().to_string()),
        cfg.block,
        all.first().map(|s| s.frames).unwrap_or(0)
    );
    println!(
        "| mag | modes | alpha | modal error ratio | modal gain | modal SNR (noisy) | flux change (e-) | noiseless flux (e-) | mean sigma (e-) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for s in &all {
        println!(
            "| {} | {} | {:.2} | {:.3} | {:.3} | {:.3} ({:.3}) | {:+.2} | {:.1} | {:.3} |",
            s.mag,
            s.n_modes,
            s.alpha,
            s.modal_error_ratio,
            s.modal_gain,
            s.modal_snr_median,
            s.modal_snr_median_noisy,
            s.flux_change_mean,
            s.noiseless_flux_mean,
            s.sigma_mean
        );
    }
    let mut mags: Vec<&tetrad_experiments::reference::Score> = Vec::new();
    for s in &all {
        if !mags.iter().any(|m| m.mag == s.mag) {
            mags.push(s);
        }
    }
    for s in mags {
        println!(
            "mag {}: floors of the modal error ratio on these frames: no modal signal {:.3}, \
             oracle per-mode Wiener shrinkage of the noisy slopes {:.3}",
            s.mag, s.zero_signal_ratio, s.oracle_wiener_ratio
        );
    }
    eprintln!("evaluated in {:.1} s", t0.elapsed().as_secs_f64());
    if let Some(path) = out {
        let doc =
            serde_json::json!({ "scores": all, "config": cfg, "data": dir.display().to_string() });
        let doc = tetrad_experiments::provenance::stamp(doc);
        write_bytes_atomic(path, serde_json::to_string_pretty(&doc)?.as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
