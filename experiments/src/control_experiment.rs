//! `tetrad experiment control`: paired closed loops of the noisy and the denoised loop with
//! fixed and tuned modal control, α tables and per-mode α, on evaluation seeds (< 1000).
//!
//! Configurations (every one sees the same atmosphere and noise draws for a given seed):
//! - A: noisy, gain 0.4, Table-2 modes (the paper's baseline);
//! - B: noisy, tuned (OMGI per-mode gains, modes, normalisation);
//! - C: the paper's filter, α = 1.75, gain 0.4, Table 2 (the paper);
//! - D: α table by flux, gain 0.4, Table 2;
//! - E: per-mode α_k (hybrid: α_k = 0 is the noisy frame), gain 0.4, Table 2;
//! - F: the tuned denoised profile (best α + OMGI gains + modes + normalisation);
//! - G: noisy, B's modes and normalisation, CLOSE online gains;
//! - H: F's α, modes and normalisation, CLOSE online gains (gain ceiling 3);
//! - I: F with the per-pixel noise-map model (pilot: the previous denoised frame);
//! - J: the tuned hybrid: per mode, the noisy or denoised measurement (α_k) whose OMGI-modelled
//!   residual is lower, with its OMGI gain;
//! - K, L (with a predictive tuned file, [`ControlOptions::predictive`]): the best noisy and
//!   the best denoised predictive loop (`tetrad tune --predictive-from`: POLC, Kalman or the
//!   linear predictor on B's and F's profiles, or their integrator where none beat it).
//!
//! F is the best denoised profile of the tuning by validation SR (OMGI with a global α, a
//! scalar gain, or the hybrid); B the best noisy one (OMGI or a scalar gain).

use std::path::Path;

use anyhow::{Context, Result};
use serde::Serialize;
use tetrad_denoise::{AlphaSchemeConfig, DenoiseConfig, NoiseKind, PilotKind, TableAxis};
use tetrad_sim::control::CloseConfig;
use tetrad_sim::{ControllerConfig, ScaoConfig};

use crate::control::{
    CaseOutcome, LoopCase, TunedFile, apply_profile, limiting_magnitude, loop_filter,
    run_cases_cached, with_seed,
};
use crate::npy::write_bytes_atomic;
use crate::plot::{Axes, RangePoint, lines_with_range};

/// Options of the experiment.
#[derive(Clone, Debug)]
pub struct ControlOptions {
    /// Magnitudes.
    pub mags: Vec<f64>,
    /// Evaluation seeds (< 1000).
    pub seeds: Vec<u64>,
    /// Loop steps.
    pub iterations: usize,
    /// Steps discarded.
    pub discard: usize,
    /// Magnitude of the per-mode residual variance plot.
    pub variance_mag: f64,
    /// Modes recorded for it.
    pub variance_modes: usize,
    /// Predictive profiles (from `tetrad tune --predictive-from`): adds K and L.
    pub predictive: Option<TunedFile>,
}

/// The predictive configurations' labels (with [`ControlOptions::predictive`]).
pub const PREDICTIVE_CONFIGS: [&str; 2] = ["K noisy predictive", "L paper predictive"];

/// The labels of a run: [`CONFIGS`], then [`PREDICTIVE_CONFIGS`] with a predictive file.
pub fn labels(opts: &ControlOptions) -> Vec<&'static str> {
    let mut v = CONFIGS.to_vec();
    if opts.predictive.is_some() {
        v.extend(PREDICTIVE_CONFIGS);
    }
    v
}

/// The configurations' labels, in report order.
pub const CONFIGS: [&str; 10] = [
    "A noisy g0.4",
    "B noisy tuned",
    "C paper α1.75 g0.4",
    "D α table g0.4",
    "E per-mode α g0.4",
    "F paper tuned",
    "G noisy CLOSE",
    "H paper CLOSE",
    "I paper tuned + map",
    "J hybrid tuned",
];

/// Build the cases of one magnitude and seed.
fn cases_at(
    base: &ScaoConfig,
    tuned: &TunedFile,
    predictive: Option<&TunedFile>,
    mag: f64,
    seed: u64,
    kl: Option<usize>,
) -> Result<Vec<LoopCase>> {
    let mut cfg = with_seed(base, seed);
    cfg.run.magnitude = mag;
    let den = |a: f64, c: &ScaoConfig| {
        loop_filter(
            c,
            DenoiseConfig {
                alpha: a,
                ..DenoiseConfig::default()
            },
        )
    };
    let case = |label: &str, config: ScaoConfig, denoise: Option<DenoiseConfig>| LoopCase {
        label: label.to_string(),
        config,
        denoise,
        telemetry: true,
        kl_modes: kl,
    };
    let pn = tuned
        .profile(false, mag)
        .context("the tuned file has no noisy profile")?;
    let pd = tuned
        .profile(true, mag)
        .context("the tuned file has no denoised profile")?;
    let mut out = Vec::new();
    out.push(case(CONFIGS[0], cfg.clone(), None));
    let mut b = cfg.clone();
    apply_profile(&mut b, None, pn);
    out.push(case(CONFIGS[1], b.clone(), None));
    out.push(case(CONFIGS[2], cfg.clone(), Some(den(1.75, &cfg))));
    let mut d = den(1.75, &cfg);
    d.alpha_scheme = AlphaSchemeConfig::Table {
        by: TableAxis::Flux,
        points: tuned.alpha_table.clone(),
    };
    out.push(case(CONFIGS[3], cfg.clone(), Some(d)));
    let mut e = den(1.75, &cfg);
    let am = tuned
        .alpha_modes_at(mag)
        .context("the tuned file has no per-mode α")?;
    e.alpha_scheme = AlphaSchemeConfig::PerMode {
        alphas: am.alphas.clone(),
    };
    let mut ec = cfg.clone();
    ec.control.modes = Some(am.alphas.len());
    out.push(case(CONFIGS[4], ec, Some(e)));
    let mut f = cfg.clone();
    let mut fd = den(1.75, &cfg);
    apply_profile(&mut f, Some(&mut fd), pd);
    out.push(case(CONFIGS[5], f.clone(), Some(fd.clone())));
    let mut g = b.clone();
    g.control.controller = ControllerConfig::Close(CloseConfig::default());
    out.push(case(CONFIGS[6], g, None));
    let mut h = f.clone();
    h.control.controller = ControllerConfig::Close(CloseConfig {
        gain_max: 3.0,
        ..CloseConfig::default()
    });
    out.push(case(CONFIGS[7], h, Some(fd.clone())));
    let mut id = fd;
    id.noise = NoiseKind::Map;
    id.pilot = PilotKind::Previous;
    out.push(case(CONFIGS[8], f, Some(id)));
    let ph = tuned
        .hybrid_at(mag)
        .context("the tuned file has no hybrid profile")?;
    let mut j = cfg.clone();
    let mut jd = den(1.75, &cfg);
    apply_profile(&mut j, Some(&mut jd), ph);
    out.push(case(CONFIGS[9], j, Some(jd)));
    if let Some(p) = predictive {
        let kp = p
            .profile(false, mag)
            .context("the predictive file has no noisy profile")?;
        let mut k = cfg.clone();
        apply_profile(&mut k, None, kp);
        out.push(case(PREDICTIVE_CONFIGS[0], k, None));
        let lp = p
            .profile(true, mag)
            .context("the predictive file has no denoised profile")?;
        let mut l = cfg.clone();
        let mut ld = den(1.75, &cfg);
        apply_profile(&mut l, Some(&mut ld), lp);
        out.push(case(PREDICTIVE_CONFIGS[1], l, Some(ld)));
    }
    if kl.is_some() {
        // the open loop (gain 0): the turbulence's variance per mode
        let mut o = cfg.clone();
        o.control.gain = 0.0;
        out.push(LoopCase {
            label: "open loop".into(),
            config: o,
            denoise: None,
            telemetry: false,
            kl_modes: kl,
        });
    }
    Ok(out)
}

/// Summary of one configuration at one magnitude.
#[derive(Clone, Debug, Serialize)]
pub struct Cell {
    /// Configuration.
    pub config: String,
    /// Magnitude.
    pub magnitude: f64,
    /// SR (Maréchal 2.2 µm) per seed.
    pub sr: Vec<f64>,
    /// Long-exposure K SR per seed.
    pub sr_le: Vec<f64>,
    /// Residual RMS per seed (nm).
    pub rms_nm: Vec<f64>,
    /// Loop modal gain per seed.
    pub modal_gain: Vec<f64>,
    /// Controlled modes.
    pub modes: usize,
    /// Runs that diverged.
    pub diverged: usize,
    /// Median ms per loop step.
    pub ms_per_step: f64,
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}
fn min(v: &[f64]) -> f64 {
    v.iter().copied().fold(f64::INFINITY, f64::min)
}
fn max(v: &[f64]) -> f64 {
    v.iter().copied().fold(f64::NEG_INFINITY, f64::max)
}

/// A Markdown table: one row per entry of `rows`, one column per magnitude.
fn table(
    md: &mut String,
    title: &str,
    mags: &[f64],
    rows: &[&str],
    cell: &dyn Fn(&str, f64) -> String,
) {
    md.push_str(&format!("\n## {title}\n\n| config |"));
    for m in mags {
        md.push_str(&format!(" {m} |"));
    }
    md.push_str("\n|---|");
    for _ in mags {
        md.push_str("---|");
    }
    md.push('\n');
    for r in rows {
        md.push_str(&format!("| {r} |"));
        for &m in mags {
            md.push_str(&format!(" {} |", cell(r, m)));
        }
        md.push('\n');
    }
}

/// Run the experiment and write `control.md`, `control.json` and the PNGs into `out`.
pub fn run(
    base: &ScaoConfig,
    tuned: &TunedFile,
    tuned_path: &Path,
    opts: &ControlOptions,
    out: &Path,
    tick: &(dyn Fn() + Sync),
) -> Result<String> {
    run_resumable(base, tuned, tuned_path, opts, out, None, tick)
}

/// [`run`] with a run cache (`runs`, e.g. `OUT/runs`): every loop's outcome is kept there and a
/// rerun takes the finished ones from it ([`crate::control::run_cases_cached`]).
pub fn run_resumable(
    base: &ScaoConfig,
    tuned: &TunedFile,
    tuned_path: &Path,
    opts: &ControlOptions,
    out: &Path,
    runs: Option<&Path>,
    tick: &(dyn Fn() + Sync),
) -> Result<String> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut base = base.clone();
    base.run.iterations = opts.iterations;
    base.run.discard = opts.discard;
    let mut cases = Vec::new();
    for &m in &opts.mags {
        for &s in &opts.seeds {
            let kl = ((m - opts.variance_mag).abs() < 1e-9).then_some(opts.variance_modes);
            cases.extend(cases_at(&base, tuned, opts.predictive.as_ref(), m, s, kl)?);
        }
    }
    let t0 = std::time::Instant::now();
    let outcomes: Vec<CaseOutcome> = run_cases_cached(&cases, runs, tick)
        .into_iter()
        .collect::<Result<_>>()?;
    let wall_s = t0.elapsed().as_secs_f64();
    let cell = |c: &str, m: f64| -> Cell {
        let runs: Vec<&CaseOutcome> = outcomes
            .iter()
            .filter(|o| o.label == c && o.magnitude == m)
            .collect();
        Cell {
            config: c.into(),
            magnitude: m,
            sr: runs.iter().map(|o| o.result.sr_marechal_2200nm).collect(),
            sr_le: runs.iter().map(|o| o.result.sr_long_exposure_k).collect(),
            rms_nm: runs.iter().map(|o| o.result.residual_rms_nm).collect(),
            modal_gain: runs.iter().filter_map(|o| o.modal_gain).collect(),
            modes: runs.first().map_or(0, |o| o.result.modes),
            diverged: runs.iter().filter(|o| o.result.diverged).count(),
            ms_per_step: mean(
                &runs
                    .iter()
                    .map(|o| o.result.ms_per_iteration_median)
                    .collect::<Vec<_>>(),
            ),
        }
    };
    let all = labels(opts);
    let cells: Vec<Cell> = all
        .iter()
        .flat_map(|c| opts.mags.iter().map(move |&m| (c, m)))
        .map(|(c, m)| cell(c, m))
        .collect();
    let get = |c: &str, m: f64| cells.iter().find(|x| x.config == c && x.magnitude == m);
    // limiting magnitudes
    let lim = |c: &str, level: f64| {
        let pts: Vec<(f64, f64)> = opts
            .mags
            .iter()
            .filter_map(|&m| get(c, m).map(|x| (m, mean(&x.sr))))
            .collect();
        limiting_magnitude(&pts, level)
    };
    let fmt_lim = |v: Option<f64>| v.map_or("–".to_string(), |x| format!("{x:.2}"));
    let mut md = String::new();
    md.push_str(
        "# Modal control and α schemes in the closed loop (`tetrad experiment control`)\n\n",
    );
    md.push_str(&format!(
        "vlt-paper preset, 1 kHz, RON 1 e-; {} steps ({} discarded); evaluation seeds {:?} (atmosphere S, noise S + 1), \
         every configuration on the same draws; tuned profiles from `{}` (training seeds 1000 and 1010 only). \
         Wall time {:.0} s on this machine ({} loops).\n\n",
        opts.iterations,
        opts.discard,
        opts.seeds,
        tuned_path.display(),
        wall_s,
        cases.len()
    ));
    md.push_str("Configurations: A noisy, gain 0.4, Table-2 modes (paper baseline); B noisy, tuned (OMGI per-mode gains, modes, normalisation); \
         C paper's filter α 1.75, gain 0.4, Table 2; D α table by flux, gain 0.4; E per-mode α_k (0 = noisy frame), gain 0.4; \
         F tuned denoised (α, OMGI gains, modes, normalisation); G noisy with B's modes and CLOSE gains; \
         H F's α/modes with CLOSE gains; I F with the per-pixel noise-map model (pilot: previous denoised frame); \
         J the tuned hybrid (per mode the noisy or the denoised measurement, whichever OMGI models lower, with its OMGI gain). \
         B and F are the best candidates of the tuning by validation SR on the training seed 1010 (OMGI, a scalar gain on the Table-2 modes, or for F the hybrid); \
         the profile chosen at each magnitude is listed below.\n\n");
    md.push_str("| magnitude | B (noisy) | F (denoised) |\n|---|---|---|\n");
    for &m in &opts.mags {
        let show = |p: Option<&crate::control::TunedProfile>| {
            p.map_or("–".to_string(), |p| {
                format!(
                    "{}, {} modes, {:?}{}",
                    p.method,
                    p.modes,
                    p.normalisation,
                    p.alpha.map(|a| format!(", α {a}")).unwrap_or_default()
                )
            })
        };
        md.push_str(&format!(
            "| {m} | {} | {} |\n",
            show(tuned.profile(false, m)),
            show(tuned.profile(true, m))
        ));
    }
    md.push('\n');
    let grid = |md: &mut String, title: &str, rows: &[&str], f: &dyn Fn(&str, f64) -> String| {
        table(md, title, &opts.mags, rows, f)
    };
    grid(
        &mut md,
        "SR (Maréchal, 2.2 µm): seed mean [min, max]",
        &all,
        &|c, m| {
            get(c, m).map_or("–".into(), |x| {
                let dv = if x.diverged > 0 {
                    format!(" ({} div.)", x.diverged)
                } else {
                    String::new()
                };
                format!(
                    "{:.3} [{:.3}, {:.3}]{dv}",
                    mean(&x.sr),
                    min(&x.sr),
                    max(&x.sr)
                )
            })
        },
    );
    grid(
        &mut md,
        "Long-exposure K-band SR (on-axis PSF), seed mean, and residual RMS — the SR to read where the residual exceeds ~400 nm",
        &all,
        &|c, m| {
            get(c, m).map_or("–".into(), |x| {
                format!("{:.3} ({:.0} nm)", mean(&x.sr_le), mean(&x.rms_nm))
            })
        },
    );
    grid(
        &mut md,
        "Modal gain of the loop's measurement (Σ m·e / Σ e², controlled modes), seed mean, and controlled modes",
        &all,
        &|c, m| {
            get(c, m).map_or("–".into(), |x| {
                format!("{:.2} ({} modes)", mean(&x.modal_gain), x.modes)
            })
        },
    );
    // paired differences
    let paired = |c: &str, r: &str, m: f64| -> Vec<f64> {
        match (get(c, m), get(r, m)) {
            (Some(a), Some(b)) => a.sr.iter().zip(&b.sr).map(|(x, y)| x - y).collect(),
            _ => Vec::new(),
        }
    };
    for (r, name) in [(CONFIGS[0], "A"), (CONFIGS[1], "B")] {
        let others: Vec<&str> = all.iter().copied().filter(|c| *c != r).collect();
        grid(
            &mut md,
            &format!("ΔSR against {name} (paired per seed, points): mean [min, max]"),
            &others,
            &|c, m| {
                let d: Vec<f64> = paired(c, r, m).iter().map(|x| 100.0 * x).collect();
                format!("{:+.1} [{:+.1}, {:+.1}]", mean(&d), min(&d), max(&d))
            },
        );
    }
    md.push_str("\n## Limiting magnitude (seed-mean SR crossing 50 / 30 / 10 %, linear interpolation on the grid)\n\n| config | 50 % | 30 % | 10 % |\n|---|---|---|---|\n");
    for c in all.iter().copied() {
        md.push_str(&format!(
            "| {c} | {} | {} | {} |\n",
            fmt_lim(lim(c, 0.5)),
            fmt_lim(lim(c, 0.3)),
            fmt_lim(lim(c, 0.1))
        ));
    }
    // targets
    let (fa, aa, bb) = (
        lim(CONFIGS[5], 0.3),
        lim(CONFIGS[0], 0.3),
        lim(CONFIGS[1], 0.3),
    );
    md.push_str("\n## Targets of the control study\n\n");
    let diff = |x: Option<f64>, y: Option<f64>| match (x, y) {
        (Some(x), Some(y)) => format!("{:+.2} mag", x - y),
        _ => "not on the grid".into(),
    };
    md.push_str(&format!(
        "- F over A, limiting magnitude at 30 %: {} (target ≥ +1.0).\n",
        diff(fa, aa)
    ));
    md.push_str(&format!(
        "- F over B, limiting magnitude at 30 %: {} (target ≥ +0.3).\n",
        diff(fa, bb)
    ));
    if opts.mags.contains(&15.5) {
        let d: Vec<String> = paired(CONFIGS[5], CONFIGS[1], 15.5)
            .iter()
            .map(|x| format!("{:+.1}", 100.0 * x))
            .collect();
        md.push_str(&format!(
            "- F − B at mag 15.5 per seed (points): {} (target ≥ +5 on every seed).\n",
            d.join(", ")
        ));
    }
    if opts.predictive.is_some() {
        let (k, l) = (PREDICTIVE_CONFIGS[0], PREDICTIVE_CONFIGS[1]);
        md.push_str(&format!(
            "- K over B, limiting magnitude at 30 %: {} (target ≥ +0.5 frozen, ≥ +0.25 at boiling 0.99).\n",
            diff(lim(k, 0.3), bb)
        ));
        if opts.mags.contains(&16.0) {
            let d: Vec<String> = paired(k, CONFIGS[1], 16.0)
                .iter()
                .map(|x| format!("{:+.1}", 100.0 * x))
                .collect();
            md.push_str(&format!(
                "- K − B at mag 16 per seed (points): {} (target ≥ +10 on every seed, frozen flow).\n",
                d.join(", ")
            ));
        }
        md.push_str(&format!(
            "- L over K, limiting magnitude at 30 %: {} (target ≥ +0.2).\n",
            diff(lim(l, 0.3), lim(k, 0.3))
        ));
    }
    let mut worst: Option<(f64, f64)> = None;
    for &m in opts.mags.iter().filter(|m| **m >= 15.0) {
        for d in paired(CONFIGS[5], CONFIGS[2], m) {
            if worst.is_none_or(|w| d < w.1) {
                worst = Some((m, d));
            }
        }
    }
    if let Some((m, d)) = worst {
        md.push_str(&format!(
            "- F − C from mag 15 on, worst seed: {:+.1} points at mag {m} (target ≥ 0 on every seed and magnitude).\n",
            100.0 * d
        ));
    }
    if opts.predictive.is_some() {
        md.push_str("\nPredictive profiles (K: noisy, L: denoised):\n\n| magnitude | K | L |\n|---|---|---|\n");
        if let Some(p) = &opts.predictive {
            for &m in &opts.mags {
                let show = |d: bool| {
                    p.profile(d, m).map_or("–".to_string(), |q| {
                        format!("{}, {} modes", q.method, q.modes)
                    })
                };
                md.push_str(&format!("| {m} | {} | {} |\n", show(false), show(true)));
            }
        }
    }
    // per-mode residual variance at the variance magnitude
    let var_of = |c: &str| -> Option<Vec<f64>> {
        let runs: Vec<&Vec<f64>> = outcomes
            .iter()
            .filter(|o| o.label == c && (o.magnitude - opts.variance_mag).abs() < 1e-9)
            .filter_map(|o| o.kl_variance.as_ref())
            .collect();
        let n = runs.first()?.len();
        Some(
            (0..n)
                .map(|k| runs.iter().map(|v| v[k]).sum::<f64>() / runs.len() as f64)
                .collect(),
        )
    };
    let mut var_series: Vec<(String, Vec<RangePoint>)> = Vec::new();
    let mut var_configs = vec![CONFIGS[0], CONFIGS[1], CONFIGS[2], CONFIGS[5]];
    if opts.predictive.is_some() {
        var_configs.extend(PREDICTIVE_CONFIGS);
    }
    var_configs.push("open loop");
    let bands = [(0usize, 2usize), (2, 10), (10, 40), (40, 100), (100, 200)];
    let rows: Vec<(&str, Vec<f64>)> = var_configs
        .iter()
        .filter_map(|c| var_of(c).map(|v| (*c, v)))
        .collect();
    if !rows.is_empty() {
        md.push_str(&format!(
            "\n## Residual variance per KL mode band at mag {} (nm², seed mean; the sum over the band)\n\n| config |",
            opts.variance_mag
        ));
        for (a, b) in bands {
            md.push_str(&format!(" modes {}–{} |", a + 1, b));
        }
        md.push_str(" total |\n|---|");
        for _ in bands {
            md.push_str("---|");
        }
        md.push_str("---|\n");
        for (c, v) in &rows {
            md.push_str(&format!("| {c} |"));
            for (a, b) in bands {
                let hi = b.min(v.len());
                let sum: f64 = v[a.min(hi)..hi].iter().sum();
                md.push_str(&format!(" {:.0} |", sum * 1e18));
            }
            md.push_str(&format!(" {:.0} |\n", v.iter().sum::<f64>() * 1e18));
        }
    }
    for c in var_configs {
        if let Some(v) = var_of(c) {
            var_series.push((
                c.to_string(),
                v.iter()
                    .enumerate()
                    .map(|(k, &x)| {
                        let nm2 = x * 1e18;
                        ((k + 1) as f64, nm2, nm2, nm2)
                    })
                    .collect(),
            ));
        }
    }
    if let (Some(ve), Some(vc)) = (var_of(CONFIGS[4]), var_of(CONFIGS[2])) {
        let hi = 40.min(ve.len()).min(vc.len());
        if hi > 4 {
            let (se, sc): (f64, f64) = (ve[3..hi].iter().sum(), vc[3..hi].iter().sum());
            let better = (3..hi).filter(|&k| ve[k] < vc[k]).count();
            md.push_str(&format!(
                "\n## Per-mode α at mag {}: residual variance of KL modes 4–40, E against C\n\n\
                 Sum over modes 4–{hi}: E {:.1} nm², C {:.1} nm² (E/C = {:.3}); E lower on {better} of {} modes.\n",
                opts.variance_mag,
                se * 1e18,
                sc * 1e18,
                se / sc,
                hi - 3
            ));
        }
    }
    md.push_str("\nPlots: `sr_vs_mag.png` (seed mean, range bars), `delta_vs_a.png`, `delta_vs_b.png`, `modal_variance.png` (residual variance per KL mode at the variance magnitude, seed mean), `alpha_k.png` (the per-mode α_k of E).\n");
    // plots
    let sr_series: Vec<(String, Vec<RangePoint>)> = all
        .iter()
        .map(|c| {
            (
                c.to_string(),
                opts.mags
                    .iter()
                    .filter_map(|&m| get(c, m))
                    .map(|x| (x.magnitude, mean(&x.sr), min(&x.sr), max(&x.sr)))
                    .collect(),
            )
        })
        .collect();
    let plot_err = |e: Box<dyn std::error::Error>| anyhow::anyhow!("plot: {e}");
    let png = |name: &str| out.join(name);
    lines_with_range(
        &png("sr_vs_mag.png"),
        "vlt-paper: SR (Maréchal, 2.2 µm) vs magnitude, seed range",
        "guide-star magnitude",
        "SR",
        &sr_series,
        Axes::default(),
    )
    .map_err(plot_err)?;
    for (r, file) in [
        (CONFIGS[0], "delta_vs_a.png"),
        (CONFIGS[1], "delta_vs_b.png"),
    ] {
        let series: Vec<(String, Vec<RangePoint>)> = all
            .iter()
            .filter(|c| **c != r)
            .map(|c| {
                (
                    c.to_string(),
                    opts.mags
                        .iter()
                        .map(|&m| {
                            let d: Vec<f64> = paired(c, r, m).iter().map(|x| 100.0 * x).collect();
                            (m, mean(&d), min(&d), max(&d))
                        })
                        .collect(),
                )
            })
            .collect();
        lines_with_range(
            &png(file),
            &format!("ΔSR against {r} (paired, points)"),
            "guide-star magnitude",
            "ΔSR (points)",
            &series,
            Axes {
                y_from_zero: false,
                ..Axes::default()
            },
        )
        .map_err(plot_err)?;
    }
    if !var_series.is_empty() {
        lines_with_range(
            &png("modal_variance.png"),
            &format!("Residual variance per KL mode, mag {}", opts.variance_mag),
            "KL mode",
            "variance (nm²)",
            &var_series,
            Axes {
                log_y: true,
                markers: false,
                ..Axes::default()
            },
        )
        .map_err(plot_err)?;
    }
    let ak: Vec<(String, Vec<RangePoint>)> = tuned
        .alpha_modes
        .iter()
        .map(|am| {
            (
                format!("mag {}", am.magnitude),
                am.alphas
                    .iter()
                    .enumerate()
                    .map(|(k, &a)| ((k + 1) as f64, a, a, a))
                    .collect(),
            )
        })
        .collect();
    if !ak.is_empty() {
        lines_with_range(
            &png("alpha_k.png"),
            "Per-mode α_k of E (0 = noisy frame), from the training seeds",
            "KL mode",
            "α_k",
            &ak,
            Axes::default(),
        )
        .map_err(plot_err)?;
    }
    let doc = serde_json::json!({
        "experiment": "control",
        "mags": opts.mags,
        "seeds": opts.seeds,
        "iterations": opts.iterations,
        "discard": opts.discard,
        "wall_s": wall_s,
        "tuned_file": tuned_path.display().to_string(),
        "cells": cells,
        "runs": outcomes,
        "limiting_magnitude": all.iter().map(|c| serde_json::json!({
            "config": c, "sr50": lim(c, 0.5), "sr30": lim(c, 0.3), "sr10": lim(c, 0.1)
        })).collect::<Vec<_>>(),
        "base_config": base,
    });
    write_bytes_atomic(
        &out.join("control.json"),
        serde_json::to_string_pretty(&crate::provenance::stamp(doc))?.as_bytes(),
    )?;
    write_bytes_atomic(&out.join("control.md"), md.as_bytes())?;
    Ok(md)
}
