//! `tetrad experiment compare-noise`: the noise models on the OOPAO frames and our loop's frames.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use ndarray::Axis;
use tetrad_denoise::DenoiseConfig;
use tetrad_experiments::loop_run::load_config;
use tetrad_experiments::npy::write_bytes_atomic;
use tetrad_experiments::reference::{OopaoReference, default_data_dir};

use super::common::pool;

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

/// `tetrad experiment compare-noise`, on a pool of `--threads` workers.
pub fn run(args: &Args) -> Result<()> {
    let pool = pool(args.threads)?;
    let runs = args.runs.clone().unwrap_or_else(|| args.out.join("runs"));
    pool.install(|| compare_noise(&args.out, &runs, args.iterations, args.frames, args.alpha))
}

/// The body of `compare-noise`: writes compare_noise.{md,json,png} in `out`, prints the table.
fn compare_noise(
    out: &Path,
    runs: &Path,
    iterations: usize,
    n_frames: usize,
    alpha: f64,
) -> Result<()> {
    use tetrad_experiments::cache::cached;
    let runs = Some(runs);
    use tetrad_experiments::compare_noise::{
        Truth, hot_pixel_check, loop_frames, markdown, models, oopao_detector, run_case,
    };
    use tetrad_experiments::reference::ModalProjector;
    if iterations <= 50 {
        bail!("--iterations must be > 50 (the first 50 steps are discarded)");
    }
    if n_frames == 0 || n_frames > 200 {
        bail!("--frames must be in 1..=200");
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let base = DenoiseConfig {
        alpha,
        ..DenoiseConfig::default()
    };
    base.validate()?;
    let n_models = models(&base, oopao_detector()).len();
    // loop cases: (label, RON, EM gain, filter-side detector)
    let loop_cases: Vec<(String, f64, f64)> = vec![
        ("loop RON 0.1".into(), 0.1, 1.0),
        ("loop RON 1".into(), 1.0, 1.0),
        ("loop RON 3".into(), 3.0, 1.0),
        ("loop EMCCD G=100 RON 10".into(), 10.0, 100.0),
    ];
    let total = ((2 + loop_cases.len()) * n_models) as u64;
    let pb = ProgressBar::new(total);
    pb.set_style(
        ProgressStyle::with_template(
            "{msg:30} {bar:40} {pos}/{len} model runs {elapsed} (eta {eta})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let mut rows = Vec::new();
    let reference = OopaoReference::load(&default_data_dir())?;
    let mut hot = None;
    for mag in [14u32, 16] {
        pb.set_message(format!("OOPAO mag {mag}"));
        let set = reference.magnitude(mag)?;
        let proj = ModalProjector::new(reference.im.view(), set.n_modes)?;
        let nf = n_frames.min(set.noisy.dim().0);
        let truth = Truth::of_oopao(&proj, &reference, &set, nf);
        let views: Vec<_> = set.noisy.axis_iter(Axis(0)).take(nf).collect();
        let specs = models(&base, oopao_detector());
        let key =
            serde_json::json!({"case": format!("OOPAO mag {mag}"), "frames": nf, "models": &specs});
        rows.extend(cached(runs, "compare-noise", &key, || {
            Ok(run_case(
                &format!("OOPAO mag {mag}"),
                &truth,
                &views,
                &specs,
                || pb.inc(1),
            )?)
        })?);
        pb.set_position(rows.len() as u64);
        if mag == 14 {
            // 5 hot pixels (+300 e-) inside the valid pupils, the map model, 50 frames
            let positions = [(8, 8), (12, 35), (30, 30), (36, 10), (15, 14)];
            let cfg = specs[1].config.clone();
            let k = nf.min(50);
            hot = Some(hot_pixel_check(
                &Truth {
                    modal: truth.modal[..k].to_vec(),
                    flux: truth.flux[..k].to_vec(),
                    ..truth
                },
                &views[..k],
                &cfg,
                &positions,
                300.0,
            )?);
        }
    }
    let base_loop = load_config("vlt-paper", None)?;
    for (label, ron, em) in &loop_cases {
        pb.set_message(format!("{label}: loop"));
        let mut cfg = base_loop.clone();
        cfg.run.magnitude = 14.0;
        cfg.run.iterations = iterations;
        cfg.run.discard = 50;
        cfg.detector.ron = *ron;
        cfg.detector.em_gain = *em;
        // the filter side knows the detector: rounded read noise, EM excess factor
        let det = tetrad_noise::DetectorNoise {
            ron: tetrad_noise::rounded_normal_variance(*ron).sqrt() / em,
            excess_factor: if *em > 1.0 { 2.0 } else { 1.0 },
            ..tetrad_noise::DetectorNoise::default()
        };
        let specs = models(&base, det);
        let key = serde_json::json!({"case": label, "loop": &cfg, "models": &specs});
        rows.extend(cached(runs, "compare-noise", &key, || {
            let (noisy, noiseless, im, geometry) = loop_frames(&cfg, |_| {})?;
            let proj = ModalProjector::new(im.view(), im.ncols())?;
            let truth = Truth {
                projector: &proj,
                geometry: &geometry,
                modal: noiseless
                    .iter()
                    .map(|f| geometry.slopes(f.view()).map(|s| proj.project(&s)))
                    .collect::<Result<_, _>>()?,
                flux: noiseless
                    .iter()
                    .map(|f| geometry.valid_flux(f.view()))
                    .collect(),
            };
            pb.set_message(label.clone());
            let views: Vec<_> = noisy.iter().map(|f| f.view()).collect();
            Ok(run_case(label, &truth, &views, &specs, || pb.inc(1))?)
        })?);
        pb.set_position(rows.len() as u64);
    }
    pb.finish_and_clear();
    let mut md = format!(
        "# compare-noise\n\nα = {alpha}, basis {}, {} OOPAO frames per magnitude, loop: vlt-paper mag 14, {} frames per case (steps 50..{iterations}), frames denoised in order.\n\n",
        base.basis,
        n_frames,
        iterations - 50
    );
    md.push_str(&markdown(&rows));
    if let Some((clean, with_map, without, finite)) = hot {
        md.push_str(&format!(
            "\nHot pixels (OOPAO mag 14, 50 frames, 5 pixels +300 e-, map model): modal error ratio clean {clean:.3}, hot with the bad-pixel map {with_map:.3} ({:+.1} %), hot without the map {without:.3}; output finite: {finite}\n",
            100.0 * (with_map / clean - 1.0)
        ));
    }
    print!("{md}");
    write_bytes_atomic(&out.join("compare_noise.md"), md.as_bytes())?;
    let doc = serde_json::json!({"rows": rows, "hot_pixels": hot.map(|h| serde_json::json!({"clean": h.0, "with_map": h.1, "without_map": h.2, "finite": h.3})), "config": base, "iterations": iterations, "oopao_frames": n_frames});
    write_bytes_atomic(
        &out.join("compare_noise.json"),
        serde_json::to_string_pretty(&doc)?.as_bytes(),
    )?;
    // PNG: modal error ratio per case (x = case index), one line per model
    let cases: Vec<String> = rows.iter().fold(Vec::new(), |mut v, r| {
        if !v.contains(&r.case) {
            v.push(r.case.clone());
        }
        v
    });
    let labels: Vec<String> = rows
        .iter()
        .take(n_models)
        .map(|r| r.model.clone())
        .collect();
    let series: Vec<(String, Vec<(f64, f64)>)> = labels
        .iter()
        .map(|m| {
            let pts = rows
                .iter()
                .filter(|r| &r.model == m)
                .map(|r| {
                    (
                        cases.iter().position(|c| c == &r.case).unwrap_or(0) as f64,
                        r.modal_error_ratio,
                    )
                })
                .collect();
            (m.clone(), pts)
        })
        .collect();
    let series_ref: Vec<(&str, Vec<(f64, f64)>)> = series
        .iter()
        .map(|(m, p)| (m.as_str(), p.clone()))
        .collect();
    let tmp = out.join(".compare_noise.tmp.png");
    tetrad_experiments::plot::lines(
        &tmp,
        &format!(
            "modal error ratio by noise model (cases 0..{}: {})",
            cases.len() - 1,
            cases.join(", ")
        ),
        "case",
        "modal error ratio",
        &series_ref,
    )
    .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
    std::fs::rename(&tmp, out.join("compare_noise.png"))?;
    eprintln!("wrote {}/compare_noise.{{md,json,png}}", out.display());
    Ok(())
}
