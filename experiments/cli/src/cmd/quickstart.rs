//! `tetrad quickstart`: the built-in demonstration, noisy vs denoised loops at a few magnitudes.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use tetrad_denoise::DenoiseConfig;
use tetrad_experiments::loop_run::load_config;
use tetrad_experiments::npy::write_bytes_atomic;

use super::common::run_loop;

/// Options of `tetrad quickstart`.
#[derive(clap::Args)]
pub struct Args {
    /// Output folder (results JSON and PNG).
    #[arg(long, default_value = "tetrad-quickstart")]
    out: PathBuf,
    /// Magnitudes.
    #[arg(long, value_delimiter = ',', default_value = "12,14,15,16")]
    mags: Vec<f64>,
    /// Loop steps per run (the first quarter is discarded).
    #[arg(long, default_value_t = 500)]
    iterations: usize,
    /// Threshold factor α of the denoiser.
    #[arg(long, default_value_t = 1.75)]
    alpha: f64,
}

/// `tetrad quickstart`: prints the table, writes quickstart.json and sr_vs_mag.png in `--out`.
pub fn run(args: &Args) -> Result<()> {
    let (out, mags, iterations, alpha) = (
        args.out.as_path(),
        args.mags.as_slice(),
        args.iterations,
        args.alpha,
    );
    if iterations < 8 {
        bail!("--iterations must be ≥ 8");
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let base = load_config("vlt-paper", None)?;
    let den = DenoiseConfig {
        alpha,
        ..DenoiseConfig::default()
    };
    println!(
        "vlt-paper, 1 kHz, RON 1 e-, {iterations} steps ({} discarded), same atmosphere and noise seeds for both",
        iterations / 4
    );
    println!("| mag | modes | SR noisy | SR denoised | ΔSR | RMS noisy (nm) | RMS denoised (nm) |");
    println!("|---|---|---|---|---|---|---|");
    let (mut noisy_pts, mut den_pts) = (Vec::new(), Vec::new());
    let mut rows = Vec::new();
    for &m in mags {
        let mut cfg = base.clone();
        cfg.run.magnitude = m;
        cfg.run.iterations = iterations;
        cfg.run.discard = iterations / 4;
        let (rn, _) = run_loop(&cfg, None, &format!("mag {m} noisy"))?;
        let (rd, _) = run_loop(&cfg, Some(&den), &format!("mag {m} denoised"))?;
        println!(
            "| {m} | {} | {:.3} | {:.3} | {:+.3} | {:.1} | {:.1} |",
            rn.modes,
            rn.sr_marechal_2200nm,
            rd.sr_marechal_2200nm,
            rd.sr_marechal_2200nm - rn.sr_marechal_2200nm,
            rn.residual_rms_nm,
            rd.residual_rms_nm
        );
        noisy_pts.push((m, rn.sr_marechal_2200nm));
        den_pts.push((m, rd.sr_marechal_2200nm));
        rows.push(serde_json::json!({"mag": m, "modes": rn.modes, "noisy": {"sr_marechal_2200nm": rn.sr_marechal_2200nm, "sr_long_exposure_k": rn.sr_long_exposure_k, "residual_rms_nm": rn.residual_rms_nm}, "denoised": {"sr_marechal_2200nm": rd.sr_marechal_2200nm, "sr_long_exposure_k": rd.sr_long_exposure_k, "residual_rms_nm": rd.residual_rms_nm}}));
    }
    let png = out.join("sr_vs_mag.png");
    let tmp = out.join(".sr_vs_mag.tmp.png"); // plotters picks the encoder by extension
    tetrad_experiments::plot::lines(
        &tmp,
        "vlt-paper closed loop: Strehl ratio (Maréchal, 2.2 µm)",
        "guide-star magnitude",
        "SR",
        &[
            ("noisy", noisy_pts),
            (&format!("denoised (α = {alpha})"), den_pts),
        ],
    )
    .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
    std::fs::rename(&tmp, &png)?;
    let doc =
        serde_json::json!({"runs": rows, "config": base, "denoise": den, "iterations": iterations});
    write_bytes_atomic(
        &out.join("quickstart.json"),
        serde_json::to_string_pretty(&tetrad_experiments::provenance::stamp(doc))?.as_bytes(),
    )?;
    eprintln!(
        "wrote {} and {}",
        png.display(),
        out.join("quickstart.json").display()
    );
    Ok(())
}
