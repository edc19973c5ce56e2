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
    /// Threshold factor α of the fixed-gain denoised loop.
    #[arg(long, default_value_t = 1.75)]
    alpha: f64,
    /// Tuned profiles of the tuned loops (default: the shipped vlt-paper profiles,
    /// sim/presets/vlt-paper-tuned.toml, compiled in).
    #[arg(long)]
    tuned: Option<PathBuf>,
}

/// The loops of one magnitude: the paper's fixed gain 0.4 with and without the denoiser, and
/// the tuned noisy and tuned denoised profiles (per-mode OMGI gains, modes, normalisation, α)
/// of the nearest tuned magnitude within half a magnitude.
const TUNED_REACH: f64 = 0.5;

fn side(r: &tetrad_sim::RunResult) -> serde_json::Value {
    serde_json::json!({
        "sr_marechal_2200nm": r.sr_marechal_2200nm,
        "sr_long_exposure_k": r.sr_long_exposure_k,
        "residual_rms_nm": r.residual_rms_nm,
        "modes": r.modes,
        "controller": r.controller,
    })
}

/// `tetrad quickstart`: prints the table, writes quickstart.json and sr_vs_mag.png in `--out`.
pub fn run(args: &Args) -> Result<()> {
    use tetrad_experiments::control::{TunedFile, apply_profile, loop_filter};
    let (out, mags, iterations, alpha) = (
        args.out.as_path(),
        args.mags.as_slice(),
        args.iterations,
        args.alpha,
    );
    if iterations < 8 {
        bail!("--iterations must be ≥ 8");
    }
    let tuned = match &args.tuned {
        Some(p) => TunedFile::load(&super::common::repo_path(p))?,
        None => TunedFile::vlt_paper()?,
    };
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let base = load_config("vlt-paper", None)?;
    let den = DenoiseConfig {
        alpha,
        ..DenoiseConfig::default()
    };
    println!(
        "vlt-paper, 1 kHz, RON 1 e-, {iterations} steps ({} discarded), the same atmosphere and noise seeds for every loop",
        iterations / 4
    );
    println!(
        "gain 0.4: the paper's integrator on Table-2 modes; tuned: per-mode OMGI gains, modes and α tuned on training seeds ({})",
        args.tuned
            .as_ref()
            .map(|p| p.display().to_string())
            .unwrap_or_else(|| "the shipped vlt-paper profiles".into())
    );
    println!(
        "| mag | SR noisy, gain 0.4 | SR denoised, gain 0.4 | SR tuned noisy | SR tuned denoised | best | RMS noisy (nm) | RMS denoised (nm) |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    let (mut noisy_pts, mut den_pts) = (Vec::new(), Vec::new());
    let (mut tn_pts, mut td_pts) = (Vec::new(), Vec::new());
    let mut rows = Vec::new();
    // magnitudes with and without a tuned profile in reach (for the note under the table)
    let (mut tuned_used, mut tuned_missing) = (false, false);
    for &m in mags {
        let mut cfg = base.clone();
        cfg.run.magnitude = m;
        cfg.run.iterations = iterations;
        cfg.run.discard = iterations / 4;
        let (rn, _) = run_loop(&cfg, None, &format!("mag {m} noisy"))?;
        let (rd, _) = run_loop(&cfg, Some(&den), &format!("mag {m} denoised"))?;
        // the tuned loops, as `simulate --tuned` builds them
        let near = |denoised: bool| {
            tuned
                .profile(denoised, m)
                .filter(|p| (p.magnitude - m).abs() <= TUNED_REACH)
        };
        let tn = match near(false) {
            Some(p) => {
                let mut c = cfg.clone();
                apply_profile(&mut c, None, p);
                Some((
                    p.magnitude,
                    run_loop(&c, None, &format!("mag {m} tuned noisy"))?.0,
                ))
            }
            None => None,
        };
        let td = match near(true) {
            Some(p) => {
                let mut c = cfg.clone();
                let mut d = loop_filter(&c, DenoiseConfig::default());
                apply_profile(&mut c, Some(&mut d), p);
                d.validate()?;
                Some((
                    p.magnitude,
                    run_loop(&c, Some(&d), &format!("mag {m} tuned denoised"))?.0,
                ))
            }
            None => None,
        };
        tuned_used |= tn.is_some() || td.is_some();
        tuned_missing |= tn.is_none() || td.is_none();
        let sr = |r: &Option<(f64, tetrad_sim::RunResult)>| {
            r.as_ref().map(|(_, r)| r.sr_marechal_2200nm)
        };
        let cells = [
            ("noisy, gain 0.4", Some(rn.sr_marechal_2200nm)),
            ("denoised, gain 0.4", Some(rd.sr_marechal_2200nm)),
            ("tuned noisy", sr(&tn)),
            ("tuned denoised", sr(&td)),
        ];
        let mut best = "-";
        let mut best_sr = f64::NEG_INFINITY;
        for (name, v) in cells {
            if let Some(v) = v
                && v > best_sr
            {
                (best, best_sr) = (name, v);
            }
        }
        let fmt = |v: Option<f64>| v.map(|v| format!("{v:.3}")).unwrap_or_else(|| "–".into());
        println!(
            "| {m} | {} | {} | {} | {} | {best} | {:.1} | {:.1} |",
            fmt(cells[0].1),
            fmt(cells[1].1),
            fmt(cells[2].1),
            fmt(cells[3].1),
            rn.residual_rms_nm,
            rd.residual_rms_nm
        );
        noisy_pts.push((m, rn.sr_marechal_2200nm));
        den_pts.push((m, rd.sr_marechal_2200nm));
        if let Some((_, r)) = &tn {
            tn_pts.push((m, r.sr_marechal_2200nm));
        }
        if let Some((_, r)) = &td {
            td_pts.push((m, r.sr_marechal_2200nm));
        }
        let tuned_side = |t: &Option<(f64, tetrad_sim::RunResult)>| match t {
            Some((pm, r)) => {
                let mut v = side(r);
                v["profile_magnitude"] = serde_json::json!(pm);
                v
            }
            None => serde_json::Value::Null,
        };
        rows.push(serde_json::json!({
            "mag": m,
            "modes": rn.modes,
            "noisy": side(&rn),
            "denoised": side(&rd),
            "tuned_noisy": tuned_side(&tn),
            "tuned_denoised": tuned_side(&td),
            "best": best,
        }));
    }
    if !tuned_used {
        eprintln!(
            "no tuned profile within {TUNED_REACH} mag of these magnitudes: the tuned columns are empty"
        );
    } else if tuned_missing {
        eprintln!(
            "–: no tuned profile within {TUNED_REACH} mag (the shipped profiles cover 14–17)"
        );
    }
    let png = out.join("sr_vs_mag.png");
    let tmp = out.join(".sr_vs_mag.tmp.png"); // plotters picks the encoder by extension
    let mut series: Vec<(String, Vec<(f64, f64)>)> = vec![
        ("noisy, gain 0.4".into(), noisy_pts),
        (format!("denoised (α = {alpha}), gain 0.4"), den_pts),
    ];
    if !tn_pts.is_empty() {
        series.push(("tuned noisy".into(), tn_pts));
    }
    if !td_pts.is_empty() {
        series.push(("tuned denoised".into(), td_pts));
    }
    let series: Vec<(&str, Vec<(f64, f64)>)> = series
        .iter()
        .map(|(n, p)| (n.as_str(), p.clone()))
        .collect();
    tetrad_experiments::plot::lines(
        &tmp,
        "vlt-paper closed loop: Strehl ratio (Maréchal, 2.2 µm)",
        "guide-star magnitude",
        "SR",
        &series,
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
